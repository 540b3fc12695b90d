// The per-tile checkpoint journal (tile_journal.h).
#include "tiling/tile_journal.h"

#include <fcntl.h>
#include <fmt/format.h>
#include <lz4.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <fstream>
#include <sstream>

namespace sat2dsm::tiling {

namespace {

constexpr uint32_t kRecordMagic = 0x4A543253;  // "S2TJ"
constexpr int kMaxLayers = 16;

// Fixed part of a record; followed by `layers` uint32 compressed sizes, then the payloads.
struct RecordHeader {
  uint32_t magic = kRecordMagic;
  uint32_t layers = 0;
  int64_t tile = 0;
  uint64_t checksum = 0;  // FNV-1a 64 of the size list and the payloads
};

core::Status OsError(const std::string& path, const std::string& step) {
  return core::Status::Failure(
      fmt::format("{}: {} failed ({}); check that the disk has free "
                  "space and the folder is writable",
                  path, step, std::strerror(errno)));
}

core::Status WriteAll(int fd, const std::string& path, const char* p, size_t n) {
  while (n > 0) {
    const ssize_t k = ::write(fd, p, n);
    if (k < 0 && errno == EINTR) continue;
    if (k <= 0) return OsError(path, "write");
    p += k;
    n -= static_cast<size_t>(k);
  }
  return core::Status::Ok();
}

}  // namespace

uint64_t Fnv1a64(std::string_view bytes, uint64_t seed) {
  uint64_t h = seed;
  for (const char c : bytes) {
    h ^= static_cast<unsigned char>(c);
    h *= 0x100000001b3ull;
  }
  return h;
}

std::string JournalKey::HeaderLine() const {
  return fmt::format(
      "sat2dsm tile journal v1; grid {}x{}; tile {} px; layers {}; settings {:016x}\n", width,
      height, tile_size, layers, settings_hash);
}

core::Result<std::unique_ptr<TileJournal>> TileJournal::Create(const std::string& path,
                                                               const JournalKey& key) {
  const int fd = ::open(path.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  if (fd < 0) return OsError(path, "creating the resume journal");
  std::unique_ptr<TileJournal> j(new TileJournal(path, fd, key));
  const std::string header = key.HeaderLine();
  if (core::Status st = WriteAll(fd, path, header.data(), header.size()); !st.ok()) return st;
  if (::fdatasync(fd) != 0) return OsError(path, "fdatasync");
  return j;
}

core::Result<std::unique_ptr<TileJournal>> TileJournal::Open(
    const std::string& path, const JournalKey& key,
    const std::function<core::Window(int64_t)>& windows, const Replay& replay) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return core::Status::Failure(path + ": cannot read the resume journal");
  std::string header;
  std::getline(in, header);
  JournalKey found;
  unsigned long long hash = 0;
  long long w = 0, h = 0, t = 0;
  int layers = 0;
  if (!in || std::sscanf(header.c_str(),
                         "sat2dsm tile journal v1; grid %lldx%lld; tile %lld px; layers %d; "
                         "settings %llx",
                         &w, &h, &t, &layers, &hash) != 5)
    return core::Status::Failure(
        path +
        ": not a readable resume journal (bad header); delete it, or run without "
        "--resume to start afresh");
  found = {w, h, t, layers, hash};
  std::vector<std::string> diff;
  if (found.width != key.width || found.height != key.height)
    diff.push_back(fmt::format("output grid {}x{} px (now {}x{})", found.width, found.height,
                               key.width, key.height));
  if (found.tile_size != key.tile_size)
    diff.push_back(fmt::format("--tile-size {} (now {})", found.tile_size, key.tile_size));
  if (found.layers != key.layers)
    diff.push_back(fmt::format("{} output layers (now {})", found.layers, key.layers));
  if (found.settings_hash != key.settings_hash)
    diff.push_back(
        "the settings (inputs and options other than --resume, --threads, "
        "--memory-budget, --no-progress)");
  if (!diff.empty()) {
    std::string what;
    for (size_t i = 0; i < diff.size(); ++i) what += (i ? ", " : "") + diff[i];
    return core::Status::Failure(fmt::format(
        "{}: cannot resume: the interrupted run used different settings: {}; rerun with the "
        "same settings, or without --resume to start afresh",
        path, what));
  }
  // Records, up to the first torn or corrupt one.
  std::vector<int64_t> finished;
  std::streamoff good_end = static_cast<std::streamoff>(header.size() + 1);
  for (;;) {
    RecordHeader rh;
    if (!in.read(reinterpret_cast<char*>(&rh), sizeof rh)) break;
    if (rh.magic != kRecordMagic || rh.layers != static_cast<uint32_t>(key.layers)) break;
    std::vector<uint32_t> sizes(rh.layers);
    if (!in.read(reinterpret_cast<char*>(sizes.data()),
                 static_cast<std::streamsize>(sizes.size() * sizeof(uint32_t))))
      break;
    size_t total = 0;
    for (const uint32_t s : sizes) total += s;
    if (total > (size_t{1} << 34)) break;
    std::string payload(total, '\0');
    if (!in.read(payload.data(), static_cast<std::streamsize>(total))) break;
    const uint64_t sum =
        Fnv1a64(payload, Fnv1a64({reinterpret_cast<const char*>(sizes.data()), sizes.size() * 4}));
    const core::Window core =
        rh.tile >= 0 && rh.tile < (key.width + key.tile_size - 1) / key.tile_size *
                                      ((key.height + key.tile_size - 1) / key.tile_size)
            ? windows(rh.tile)
            : core::Window{};
    if (sum != rh.checksum || core.empty()) break;
    std::vector<core::Raster<float>> layers;
    size_t off = 0;
    bool ok = true;
    for (const uint32_t s : sizes) {
      core::Raster<float> r(core);
      const int n = LZ4_decompress_safe(payload.data() + off, reinterpret_cast<char*>(r.data()),
                                        static_cast<int>(s), static_cast<int>(r.bytes()));
      ok = ok && n == static_cast<int>(r.bytes());
      off += s;
      layers.push_back(std::move(r));
    }
    if (!ok) break;
    if (core::Status st = replay(rh.tile, layers); !st.ok()) return st;
    finished.push_back(rh.tile);
    good_end = in.tellg();
  }
  in.close();
  // Cut a torn tail off so the records appended next follow the last good one.
  const int fd = ::open(path.c_str(), O_WRONLY | O_CLOEXEC);
  if (fd < 0) return OsError(path, "opening the resume journal");
  std::unique_ptr<TileJournal> j(new TileJournal(path, fd, key));
  if (::ftruncate(fd, good_end) != 0) return OsError(path, "ftruncate");
  if (::lseek(fd, 0, SEEK_END) < 0) return OsError(path, "lseek");
  j->finished_ = std::move(finished);
  j->tiles_ = static_cast<int64_t>(j->finished_.size());
  return j;
}

TileJournal::~TileJournal() {
  if (fd_ >= 0) ::close(fd_);
}

core::Status TileJournal::Append(int64_t tile, std::span<const core::Raster<float>> layers) {
  if (fd_ < 0) return core::Status::Failure("internal: append to a removed journal");
  if (layers.size() != static_cast<size_t>(key_.layers) || layers.size() > kMaxLayers)
    return core::Status::Failure("internal: journal record with the wrong layer count");
  std::vector<uint32_t> sizes;
  std::string payload;
  for (const core::Raster<float>& r : layers) {
    if (r.bytes() > static_cast<size_t>(LZ4_MAX_INPUT_SIZE))
      return core::Status::Failure(path_ +
                                   ": a tile layer is too large for the journal; use a "
                                   "smaller --tile-size");
    const int raw = static_cast<int>(r.bytes());
    const size_t off = payload.size();
    payload.resize(off + static_cast<size_t>(LZ4_compressBound(raw)));
    const int n = LZ4_compress_default(reinterpret_cast<const char*>(r.data()),
                                       payload.data() + off, raw, LZ4_compressBound(raw));
    if (n <= 0) return core::Status::Failure("internal: LZ4 compression of a tile failed");
    payload.resize(off + static_cast<size_t>(n));
    sizes.push_back(static_cast<uint32_t>(n));
  }
  RecordHeader rh;
  rh.layers = static_cast<uint32_t>(sizes.size());
  rh.tile = tile;
  const std::string_view size_bytes(reinterpret_cast<const char*>(sizes.data()), sizes.size() * 4);
  rh.checksum = Fnv1a64(payload, Fnv1a64(size_bytes));
  // One buffer, one write: a kill leaves the record whole or torn at the end, never interleaved.
  std::string rec(reinterpret_cast<const char*>(&rh), sizeof rh);
  rec.append(size_bytes);
  rec.append(payload);
  if (core::Status st = WriteAll(fd_, path_, rec.data(), rec.size()); !st.ok()) return st;
  if (::fdatasync(fd_) != 0) return OsError(path_, "fdatasync");
  ++tiles_;
  return core::Status::Ok();
}

void TileJournal::Remove() {
  if (fd_ >= 0) ::close(fd_);
  fd_ = -1;
  ::unlink(path_.c_str());
}

}  // namespace sat2dsm::tiling
