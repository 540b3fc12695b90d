// Per-tile checkpoints of a tiled run (--resume): an append-only journal <out>.partial.tiles that
// holds every finished tile's output layers, so a run killed at any point resumes where it was.
//
// Why the tiles' pixels and not only their ids: the partial BigTIFF is not a durable checkpoint.
// libtiff writes a tiled file's directory (the block offsets) only when it is flushed or closed,
// and GDAL's writes go through a stdio buffer, so after a SIGKILL the partial's blocks cannot be
// trusted. The writer also holds partly filled 256-px blocks shared by neighbouring tiles, and the
// overview levels are built from finished blocks in memory. The journal sidesteps all of it: a
// resumed run creates a fresh partial, replays the journaled tiles into it (the writer is
// order-independent: each block is complete when its pixels are, whichever tiles brought them),
// then computes only the tiles that are not in the journal. Cost: a second, LZ4-compressed copy
// of the output while the run lasts; the journal is removed when the product is committed.
//
// Format: one text header line naming what identifies the run (grid size, tile size, layers, a
// hash of the caller's settings), then one binary record per finished tile: a fixed header (magic,
// tile id, per-layer compressed sizes, FNV-1a 64 of the payload) and the LZ4-compressed layers.
// Records are appended with write(2) and fdatasync'd, so a SIGKILL (or a power cut) leaves a
// consistent prefix; a torn or corrupt record and everything after it are dropped (those tiles
// are recomputed). A header that cannot be read or does not match refuses the resume with an
// error naming the file and what differs.
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <span>
#include <string>
#include <vector>

#include "core/raster.h"
#include "core/status.h"

namespace sat2dsm::tiling {

// What a journal must match to be resumed.
struct JournalKey {
  int64_t width = 0, height = 0;  // output grid, pixels
  int64_t tile_size = 0;          // core tile side, pixels
  int layers = 1;                 // output layers per tile
  uint64_t settings_hash = 0;     // SettingsHash(the caller's settings)
  std::string HeaderLine() const;
};

// FNV-1a 64 of `bytes`: the settings hash and the records' checksum.
uint64_t Fnv1a64(std::string_view bytes, uint64_t seed = 0xcbf29ce484222325ull);

class TileJournal {
 public:
  // The journal's path for the product `out`: <out>.partial.tiles.
  static std::string PathFor(const std::string& out) { return out + ".partial.tiles"; }

  // Starts an empty journal at `path` (replacing any file there).
  static core::Result<std::unique_ptr<TileJournal>> Create(const std::string& path,
                                                           const JournalKey& key);
  // Opens the journal at `path` to resume: fails naming the field when its header differs from
  // `key` or cannot be read. `windows` gives each tile id's core window (records are checked
  // against it); each valid record is passed to `replay` as it is read (one tile in memory at a
  // time) and its id kept in finished(). A torn tail is cut off before appending.
  using Replay = std::function<core::Status(int64_t tile, std::span<const core::Raster<float>>)>;
  static core::Result<std::unique_ptr<TileJournal>> Open(
      const std::string& path, const JournalKey& key,
      const std::function<core::Window(int64_t)>& windows, const Replay& replay);
  ~TileJournal();
  TileJournal(const TileJournal&) = delete;
  TileJournal& operator=(const TileJournal&) = delete;

  // The tile ids read by Open (in journal order); empty for a new journal.
  const std::vector<int64_t>& finished() const { return finished_; }
  // Tiles the journal holds now (read by Open plus appended).
  int64_t tiles() const { return tiles_; }
  // Records that tile `tile` finished with `layers` (all layers of its core window); durable
  // (fdatasync'd) when it returns.
  core::Status Append(int64_t tile, std::span<const core::Raster<float>> layers);
  // Deletes the journal file (the product was committed).
  void Remove();

 private:
  TileJournal(std::string path, int fd, JournalKey key)
      : path_(std::move(path)), fd_(fd), key_(std::move(key)) {}
  std::string path_;
  int fd_ = -1;
  JournalKey key_;
  std::vector<int64_t> finished_;
  int64_t tiles_ = 0;
};

}  // namespace sat2dsm::tiling
