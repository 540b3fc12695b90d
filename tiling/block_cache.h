// The bounded block cache shared by all tiles and pairs of a run (Vision Workbench Core/Cache
// style): decoded image blocks under a byte budget, LRU eviction, pinned handles that are never
// evicted while in use, and a second LZ4-compressed tier so more blocks fit in the same budget.
// One instance per run (owned by the Engine), never a global; thread-safe.
#pragma once

#include <condition_variable>
#include <cstddef>
#include <cstdint>
#include <functional>
#include <list>
#include <memory>
#include <mutex>
#include <unordered_map>
#include <vector>

#include "core/raster.h"
#include "core/window.h"

namespace sat2dsm::tiling {

struct BlockKey {
  int source = 0;  // which source (image, DEM) the block belongs to
  int64_t bx = 0;  // block column / row in that source's block grid
  int64_t by = 0;
  bool operator==(const BlockKey&) const = default;
};

struct BlockKeyHash {
  size_t operator()(const BlockKey& k) const {
    return std::hash<int64_t>()((k.bx * 73856093) ^ (k.by * 19349663) ^ (int64_t{k.source} << 48));
  }
};

struct CacheStats {
  uint64_t hits = 0;       // found decoded
  uint64_t cold_hits = 0;  // found in the compressed tier (decompressed, no I/O)
  uint64_t misses = 0;     // loaded from the source
  uint64_t evictions = 0;  // blocks dropped (they will be reloaded when needed again)
  uint64_t demotions = 0;  // decoded blocks compressed into the second tier
  uint64_t discards = 0;   // blocks dropped because no read to come soon needs them (Discard)
  uint64_t waits = 0;      // times a caller waited for room held by pinned blocks
  size_t budget_bytes = 0;
  size_t bytes = 0;       // current accounted bytes (decoded + compressed + bookkeeping)
  size_t peak_bytes = 0;  // the most ever accounted at once; never above budget_bytes
  size_t hot_bytes = 0;
  size_t cold_bytes = 0;
  size_t blocks = 0;
  size_t pinned_bytes = 0;  // accounted bytes of blocks held by handles now (0 when none is out)
  double hit_rate() const {
    const uint64_t n = hits + cold_hits + misses;
    return n ? static_cast<double>(hits + cold_hits) / static_cast<double>(n) : 0.0;
  }
};

class BlockCache {
  struct Entry;

 public:
  // Fills `block` (already sized to the block's window) with the block's pixels.
  using Loader = std::function<void(core::Raster<float>& block)>;

  // `compress`: keep evicted blocks LZ4-compressed (up to half the budget) instead of dropping
  // them. Throws core::Error when the budget cannot hold a single block plus bookkeeping.
  explicit BlockCache(size_t budget_bytes, bool compress = true);
  ~BlockCache();
  BlockCache(const BlockCache&) = delete;
  BlockCache& operator=(const BlockCache&) = delete;

  // A pinned block: never evicted nor compressed while a handle to it exists.
  class Handle {
   public:
    Handle() = default;
    Handle(Handle&& o) noexcept : cache_(o.cache_), entry_(o.entry_) { o.cache_ = nullptr; }
    Handle& operator=(Handle&& o) noexcept;
    ~Handle() { Release(); }
    const core::Raster<float>& raster() const;
    explicit operator bool() const { return cache_ != nullptr; }
    void Release();

   private:
    friend class BlockCache;
    Handle(BlockCache* c, Entry* e) : cache_(c), entry_(e) {}
    BlockCache* cache_ = nullptr;
    Entry* entry_ = nullptr;
  };

  // The block `key` covering `window` of its source, loaded by `load` on a miss (outside the
  // cache lock; concurrent callers of the same key wait for the one load). Exceptions from `load`
  // propagate to the caller and leave no entry behind. Blocks of one key must always have the
  // same window: another one throws core::Error (the cache is then shared by two sets of sources).
  Handle Get(const BlockKey& key, const core::Window& window, const Loader& load);

  // Drops the block `key` when it is cached and no handle holds it: the engine calls it for a
  // block that no tile to come soon reads, so that its room comes back now rather than when the
  // LRU end reaches it (a dead block would otherwise hold the cache at its cap). Returns whether
  // it was dropped; a block read again later is loaded again.
  bool Discard(const BlockKey& key);

  CacheStats stats() const;
  size_t budget_bytes() const { return budget_; }
  // Bookkeeping bytes accounted per block on top of its pixels.
  static constexpr size_t kEntryOverhead = 256;

 private:
  enum class State { kLoading, kHot, kCold };
  struct Entry {
    BlockKey key;
    core::Window window;
    State state = State::kLoading;
    int pins = 0;
    core::Raster<float> data;         // when hot
    std::vector<char> packed;         // when cold (LZ4)
    size_t accounted = 0;             // bytes charged to the budget for this entry
    std::list<Entry*>::iterator lru;  // position in hot_lru_ or cold_lru_ when unpinned
    bool in_lru = false;
  };

  // Undoes a Pin (lock held) at scope exit unless Keep() was called.
  class PinGuard {
   public:
    PinGuard(BlockCache* c, Entry* e) : cache_(c), entry_(e) {}
    ~PinGuard();
    PinGuard(const PinGuard&) = delete;
    PinGuard& operator=(const PinGuard&) = delete;
    void Keep() { entry_ = nullptr; }
    void Release();

   private:
    BlockCache* cache_;
    Entry* entry_;
  };
  friend class BlockCacheTestPeer;  // tests corrupt a compressed block through it

  void Unpin(Entry* e);
  void UnpinLocked(Entry* e);  // lock held
  void Pin(Entry* e);          // lock held
  // Frees room for `needed` more bytes. Returns false when it had to wait (the caller re-checks
  // the map, which may have changed); throws when the request can never fit.
  bool MakeRoom(size_t needed, std::unique_lock<std::mutex>& lock);
  void Charge(Entry* e, size_t bytes);  // lock held; sets e->accounted
  void Erase(Entry* e);                 // lock held; entry must be unpinned

  const size_t budget_;
  const bool compress_;
  mutable std::mutex mutex_;
  std::condition_variable cv_;
  std::unordered_map<BlockKey, std::unique_ptr<Entry>, BlockKeyHash> map_;
  std::list<Entry*> hot_lru_;   // unpinned decoded blocks, least recent first
  std::list<Entry*> cold_lru_;  // compressed blocks, least recent first
  CacheStats stats_;
  size_t pinned_bytes_ = 0;
};

}  // namespace sat2dsm::tiling
