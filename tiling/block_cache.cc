// Bounded two-tier LRU block cache.
#include "tiling/block_cache.h"

#include <lz4.h>

#include <cstring>
#include <string>

#include "core/status.h"

namespace sat2dsm::tiling {

BlockCache::BlockCache(size_t budget_bytes, bool compress)
    : budget_(budget_bytes), compress_(compress) {
  stats_.budget_bytes = budget_bytes;
  if (budget_bytes < 4 * kEntryOverhead)
    throw core::Error("block cache budget of " + std::to_string(budget_bytes) +
                      " bytes is too small; raise --memory-budget");
}

BlockCache::~BlockCache() = default;

BlockCache::Handle& BlockCache::Handle::operator=(Handle&& o) noexcept {
  if (this != &o) {
    Release();
    cache_ = o.cache_;
    entry_ = o.entry_;
    o.cache_ = nullptr;
  }
  return *this;
}

const core::Raster<float>& BlockCache::Handle::raster() const {
  if (!cache_) throw core::Error("internal: empty block handle");
  return entry_->data;
}

void BlockCache::Handle::Release() {
  if (cache_) cache_->Unpin(entry_);
  cache_ = nullptr;
}

void BlockCache::Pin(Entry* e) {
  if (e->pins++ == 0) {
    if (e->in_lru) (e->state == State::kCold ? cold_lru_ : hot_lru_).erase(e->lru);
    e->in_lru = false;
    pinned_bytes_ += e->accounted;
  }
}

void BlockCache::UnpinLocked(Entry* e) {
  if (--e->pins == 0) {
    pinned_bytes_ -= e->accounted;
    auto& list = e->state == State::kCold ? cold_lru_ : hot_lru_;
    list.push_back(e);
    e->lru = std::prev(list.end());
    e->in_lru = true;
  }
}

BlockCache::PinGuard::~PinGuard() { Release(); }

void BlockCache::PinGuard::Release() {
  if (entry_) cache_->UnpinLocked(entry_);
  entry_ = nullptr;
}

void BlockCache::Unpin(Entry* e) {
  std::lock_guard<std::mutex> lock(mutex_);
  UnpinLocked(e);
  cv_.notify_all();
}

void BlockCache::Charge(Entry* e, size_t bytes) {
  stats_.bytes = stats_.bytes - e->accounted + bytes;
  if (e->pins > 0) pinned_bytes_ = pinned_bytes_ - e->accounted + bytes;
  if (e->state == State::kCold) {
    stats_.cold_bytes = stats_.cold_bytes - e->accounted + bytes;
  } else {
    stats_.hot_bytes = stats_.hot_bytes - e->accounted + bytes;
  }
  e->accounted = bytes;
  stats_.peak_bytes = std::max(stats_.peak_bytes, stats_.bytes);
}

void BlockCache::Erase(Entry* e) {
  if (e->in_lru) (e->state == State::kCold ? cold_lru_ : hot_lru_).erase(e->lru);
  Charge(e, 0);
  map_.erase(e->key);
}

bool BlockCache::MakeRoom(size_t needed, std::unique_lock<std::mutex>& lock) {
  if (needed > budget_)
    throw core::Error("a cache block of " + std::to_string(needed) +
                      " bytes does not fit the block cache budget of " + std::to_string(budget_) +
                      " bytes; raise --memory-budget");
  while (stats_.bytes + needed > budget_) {
    const bool cold_over = stats_.cold_bytes > budget_ / 2;
    if (!cold_lru_.empty() && (hot_lru_.empty() || cold_over)) {
      Entry* victim = cold_lru_.front();
      ++stats_.evictions;
      Erase(victim);
      continue;
    }
    if (!hot_lru_.empty()) {
      Entry* victim = hot_lru_.front();
      if (compress_) {
        const int raw = static_cast<int>(victim->data.bytes());
        std::vector<char> packed(static_cast<size_t>(LZ4_compressBound(raw)));
        const int n = LZ4_compress_default(reinterpret_cast<const char*>(victim->data.data()),
                                           packed.data(), raw, static_cast<int>(packed.size()));
        // Keep it compressed only when that saves a worthwhile share of its room.
        if (n > 0 && static_cast<size_t>(n) < victim->data.bytes() * 3 / 4) {
          packed.resize(static_cast<size_t>(n));
          packed.shrink_to_fit();
          hot_lru_.pop_front();
          const size_t hot_before = victim->accounted;
          victim->data = core::Raster<float>();
          victim->packed = std::move(packed);
          stats_.hot_bytes -= hot_before;
          victim->state = State::kCold;
          stats_.cold_bytes += hot_before;  // Charge moves it to the compressed size
          Charge(victim, victim->packed.size() + kEntryOverhead);
          cold_lru_.push_back(victim);
          victim->lru = std::prev(cold_lru_.end());
          ++stats_.demotions;
          continue;
        }
      }
      ++stats_.evictions;
      Erase(victim);
      continue;
    }
    // Everything left is pinned or loading: wait for a handle to be released, unless the pinned
    // blocks alone leave no room (then waiting would never end).
    if (pinned_bytes_ + needed > budget_ && stats_.bytes == pinned_bytes_)
      throw core::Error("block cache budget of " + std::to_string(budget_) +
                        " bytes is too small for the blocks in use at once (" +
                        std::to_string(pinned_bytes_) +
                        " bytes pinned); raise --memory-budget "
                        "or lower --threads");
    ++stats_.waits;
    cv_.wait(lock);
    return false;
  }
  return true;
}

BlockCache::Handle BlockCache::Get(const BlockKey& key, const core::Window& window,
                                   const Loader& load) {
  const size_t raw_bytes = static_cast<size_t>(window.area()) * sizeof(float) + kEntryOverhead;
  std::unique_lock<std::mutex> lock(mutex_);
  for (;;) {
    auto it = map_.find(key);
    if (it != map_.end()) {
      Entry* e = it->second.get();
      // A key whose block covers another window is a second set of sources in one cache (source
      // ids are per engine): its pixels would be another file's, and a caller copying `window`
      // out of it would read past the block (ASan, tests/stages/dsm/dsm_test.cc).
      if (e->window != window)
        throw core::Error("internal: block cache key (source " + std::to_string(key.source) +
                          ", block " + std::to_string(key.bx) + "," + std::to_string(key.by) +
                          ") holds a " + std::to_string(e->window.width) + " x " +
                          std::to_string(e->window.height) + " window, asked for " +
                          std::to_string(window.width) + " x " + std::to_string(window.height) +
                          ": one cache serves one set of sources");
      if (e->state == State::kLoading) {
        cv_.wait(lock);
        continue;
      }
      if (e->state == State::kHot) {
        ++stats_.hits;
        Pin(e);
        return Handle(this, e);
      }
      // Compressed tier: pin it (so it is not evicted while we make room), then decode.
      Pin(e);
      const size_t extra = raw_bytes > e->accounted ? raw_bytes - e->accounted : 0;
      bool room = false;
      try {
        room = MakeRoom(extra, lock);
      } catch (...) {
        UnpinLocked(e);
        throw;
      }
      if (!room || e->state != State::kCold) {
        // Waited: someone may have decoded it meanwhile. Drop our pin and look again.
        UnpinLocked(e);
        continue;
      }
      ++stats_.cold_hits;
      // Our pin goes on every way out but the returned handle: a corrupt block or a failed
      // allocation must not leave the block pinned (never evictable) for the rest of the run.
      PinGuard guard(this, e);
      core::Raster<float> data(e->window);
      const int n =
          LZ4_decompress_safe(e->packed.data(), reinterpret_cast<char*>(data.data()),
                              static_cast<int>(e->packed.size()), static_cast<int>(data.bytes()));
      if (n != static_cast<int>(data.bytes())) {
        guard.Release();
        // Dropped, so that the next request loads it from its source again.
        if (e->pins == 0) {
          ++stats_.evictions;
          Erase(e);
        }
        throw core::Error(
            "internal: a compressed block of the block cache did not decode (source " +
            std::to_string(key.source) + ", block " + std::to_string(key.bx) + "," +
            std::to_string(key.by) + "); run again, and report it if it repeats");
      }
      guard.Keep();
      const size_t before = e->accounted;
      stats_.cold_bytes -= before;
      e->state = State::kHot;
      stats_.hot_bytes += before;
      e->packed = std::vector<char>();
      e->data = std::move(data);
      Charge(e, raw_bytes);
      return Handle(this, e);
    }
    if (!MakeRoom(raw_bytes, lock)) continue;
    ++stats_.misses;
    auto owned = std::make_unique<Entry>();
    Entry* e = owned.get();
    e->key = key;
    e->window = window;
    e->pins = 1;
    map_.emplace(key, std::move(owned));
    Charge(e, raw_bytes);  // pinned_bytes_ follows: pins == 1 with accounted 0 before
    lock.unlock();
    core::Raster<float> data(window);
    try {
      load(data);
    } catch (...) {
      lock.lock();
      e->pins = 0;
      pinned_bytes_ -= e->accounted;
      Erase(e);
      cv_.notify_all();
      throw;
    }
    lock.lock();
    e->data = std::move(data);
    e->state = State::kHot;
    cv_.notify_all();
    return Handle(this, e);
  }
}

bool BlockCache::Discard(const BlockKey& key) {
  std::lock_guard<std::mutex> lock(mutex_);
  const auto it = map_.find(key);
  if (it == map_.end()) return false;
  Entry* e = it->second.get();
  if (e->pins > 0 || e->state == State::kLoading) return false;
  ++stats_.discards;
  Erase(e);
  cv_.notify_all();  // a caller waiting for room
  return true;
}

CacheStats BlockCache::stats() const {
  std::lock_guard<std::mutex> lock(mutex_);
  CacheStats s = stats_;
  s.blocks = map_.size();
  s.pinned_bytes = pinned_bytes_;
  return s;
}

}  // namespace sat2dsm::tiling
