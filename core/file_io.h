// Small files (reports, JSON, RPC sidecars) written atomically: the file appears under its name
// complete or not at all, and every write error becomes a Status naming the file and the OS error.
#pragma once

#include <string>
#include <string_view>

#include "core/status.h"

namespace sat2dsm::core {

// The temporary name a file is written under before the rename: `<path>.tmp.<pid>` (same folder,
// so the rename stays on one filesystem; the pid keeps concurrent writers apart).
std::string TempPathFor(const std::string& path);

// Writes `bytes` to TempPathFor(path), flushes it (fsync), renames it to `path`. On any failure
// the temporary file is removed and the Status names `path`, the step that failed and strerror
// (e.g. "No space left on device", "File too large", "Not a directory").
Status WriteFileAtomic(const std::string& path, std::string_view bytes);

// Removes `path` at destruction unless Keep() was called: for a product committed before the
// steps that complete it (its run report) ran, so that a failure in those leaves no product that
// looks finished.
class RemoveUnlessKept {
 public:
  explicit RemoveUnlessKept(std::string path) : path_(std::move(path)) {}
  ~RemoveUnlessKept();
  RemoveUnlessKept(const RemoveUnlessKept&) = delete;
  RemoveUnlessKept& operator=(const RemoveUnlessKept&) = delete;
  void Keep() { kept_ = true; }

 private:
  std::string path_;
  bool kept_ = false;
};

}  // namespace sat2dsm::core
