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

// An exclusive advisory lock (flock) on an output folder, held for the object's lifetime: two
// runs writing into one --out DIR would remove and overwrite each other's files and fail late with
// a misleading error, or leave a product mixed from both. The kernel drops the lock when the
// process ends however it ends, so a crashed run leaves nothing stale (and --resume can take it).
// The folder itself is locked: nothing is added to it.
class FolderLock {
 public:
  // Locks `dir` (an existing folder) without waiting. Fails naming `dir` when another process
  // holds it (what to do: wait for that run or choose another folder) or it cannot be opened. On
  // a filesystem that has no locks (flock fails with ENOLCK, EOPNOTSUPP, ENOSYS or EINVAL) it
  // logs a warning and holds nothing: the run goes on unguarded rather than not at all.
  static Result<FolderLock> Acquire(const std::string& dir);
  FolderLock(FolderLock&& other) noexcept : fd_(other.fd_) { other.fd_ = -1; }
  FolderLock& operator=(FolderLock&& other) noexcept;
  FolderLock(const FolderLock&) = delete;
  FolderLock& operator=(const FolderLock&) = delete;
  ~FolderLock();

 private:
  explicit FolderLock(int fd) : fd_(fd) {}
  int fd_ = -1;
};

}  // namespace sat2dsm::core
