// Block cache: budget never exceeded, pinned blocks never evicted, compressed tier, concurrent use.
#include "tiling/block_cache.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <random>
#include <thread>

#include "core/status.h"

namespace sat2dsm::tiling {

// Reaches into the cache to damage a compressed block, the one failure a test cannot cause from
// outside (LZ4 output is never corrupt in practice; memory errors and bugs make it so).
class BlockCacheTestPeer {
 public:
  // Cuts the compressed bytes of `key` in half; false when the block is not in the LZ4 tier.
  static bool CorruptCompressed(BlockCache& cache, const BlockKey& key) {
    std::lock_guard<std::mutex> lock(cache.mutex_);
    auto it = cache.map_.find(key);
    if (it == cache.map_.end() || it->second->state != BlockCache::State::kCold) return false;
    it->second->packed.resize(it->second->packed.size() / 2);
    return true;
  }
  // Whether `key` sits in the LZ4 tier (only an unpinned block gets there).
  static bool Compressed(const BlockCache& cache, const BlockKey& key) {
    std::lock_guard<std::mutex> lock(cache.mutex_);
    auto it = cache.map_.find(key);
    return it != cache.map_.end() && it->second->state == BlockCache::State::kCold;
  }
};

namespace {

constexpr int64_t kB = 64;  // block side, pixels
const size_t kBlockBytes = kB * kB * sizeof(float) + BlockCache::kEntryOverhead;

core::Window BlockWindow(int64_t bx, int64_t by) { return {bx * kB, by * kB, kB, kB}; }

// Deterministic, compressible content (12-bit-like integers) so the LZ4 tier has work to do.
float Value(const BlockKey& k, int64_t x, int64_t y) {
  return static_cast<float>((k.bx * 131 + k.by * 17 + (x / 4) + (y / 4)) % 4096);
}

BlockCache::Loader Fill(const BlockKey& k, std::atomic<int>* loads = nullptr) {
  return [k, loads](core::Raster<float>& r) {
    if (loads) ++*loads;
    for (int64_t y = 0; y < r.height(); ++y)
      for (int64_t x = 0; x < r.width(); ++x)
        r(x, y) = Value(k, r.window().x0 + x, r.window().y0 + y);
  };
}

bool Correct(const BlockKey& k, const core::Raster<float>& r) {
  for (int64_t y = 0; y < r.height(); y += 7)
    for (int64_t x = 0; x < r.width(); x += 5)
      if (r(x, y) != Value(k, r.window().x0 + x, r.window().y0 + y)) return false;
  return true;
}

TEST(BlockCache, BudgetNeverExceededAndTiersWork) {
  const size_t budget = 10 * kBlockBytes;
  BlockCache cache(budget);
  std::mt19937 rng(7);
  std::atomic<int> loads{0};
  for (int i = 0; i < 3000; ++i) {
    const BlockKey k{0, static_cast<int64_t>(rng() % 50), static_cast<int64_t>(rng() % 4)};
    BlockCache::Handle h = cache.Get(k, BlockWindow(k.bx, k.by), Fill(k, &loads));
    ASSERT_TRUE(Correct(k, h.raster())) << "block " << k.bx << "," << k.by << " corrupted";
    ASSERT_LE(cache.stats().bytes, budget);
  }
  const CacheStats s = cache.stats();
  EXPECT_LE(s.peak_bytes, budget);
  EXPECT_EQ(s.hits + s.cold_hits + s.misses, 3000u);
  EXPECT_EQ(s.misses, static_cast<uint64_t>(loads.load()));
  // 200 distinct blocks, room for 10 decoded: the compressed tier serves some requests and
  // overflows (its share is half the budget), so blocks are also evicted.
  EXPECT_GT(s.demotions, 0u);
  EXPECT_GT(s.cold_hits, 0u);
  EXPECT_GT(s.evictions, 0u);
  // With compression the cache holds more than 10 blocks' worth of distinct blocks.
  EXPECT_GT(s.blocks, 10u);
}

TEST(BlockCache, WithoutCompressionItEvictsAndNeverDemotes) {
  BlockCache cache(6 * kBlockBytes, /*compress=*/false);
  for (int i = 0; i < 50; ++i) {
    const BlockKey k{1, i % 9, 0};
    BlockCache::Handle h = cache.Get(k, BlockWindow(k.bx, k.by), Fill(k));
    ASSERT_TRUE(Correct(k, h.raster()));
  }
  const CacheStats s = cache.stats();
  EXPECT_EQ(s.demotions, 0u);
  EXPECT_EQ(s.cold_hits, 0u);
  EXPECT_GT(s.evictions, 0u);
  EXPECT_LE(s.peak_bytes, 6 * kBlockBytes);
  EXPECT_LE(s.blocks, 6u);
}

TEST(BlockCache, PinnedBlocksAreNeverEvicted) {
  BlockCache cache(5 * kBlockBytes, /*compress=*/false);
  std::vector<BlockCache::Handle> pinned;
  std::vector<const float*> data;
  for (int64_t i = 0; i < 3; ++i) {
    const BlockKey k{0, i, 100};
    pinned.push_back(cache.Get(k, BlockWindow(k.bx, k.by), Fill(k)));
    data.push_back(pinned.back().raster().data());
  }
  for (int i = 0; i < 200; ++i) {
    const BlockKey k{0, i % 20, 0};
    cache.Get(k, BlockWindow(k.bx, k.by), Fill(k));
  }
  EXPECT_GT(cache.stats().evictions, 100u);
  for (int64_t i = 0; i < 3; ++i) {
    const BlockKey k{0, i, 100};
    EXPECT_EQ(pinned[static_cast<size_t>(i)].raster().data(), data[static_cast<size_t>(i)]);
    EXPECT_TRUE(Correct(k, pinned[static_cast<size_t>(i)].raster()));
    // Still resident: getting it again is a hit, not a load.
    std::atomic<int> loads{0};
    cache.Get(k, BlockWindow(k.bx, k.by), Fill(k, &loads));
    EXPECT_EQ(loads.load(), 0) << "pinned block " << i << " was evicted";
  }
}

TEST(BlockCache, DiscardDropsAnUnpinnedBlockOnly) {
  BlockCache cache(4 * kBlockBytes);
  const BlockKey a{0, 1, 1}, b{0, 2, 1}, c{0, 3, 1};
  cache.Get(a, BlockWindow(a.bx, a.by), Fill(a));
  BlockCache::Handle held = cache.Get(b, BlockWindow(b.bx, b.by), Fill(b));
  // Filling past the budget compresses the least recently used unpinned block, a.
  for (int64_t i = 10; i < 14; ++i) {
    const BlockKey k{0, i, 0};
    cache.Get(k, BlockWindow(k.bx, k.by), Fill(k));
  }
  ASSERT_TRUE(BlockCacheTestPeer::Compressed(cache, a));
  const CacheStats before = cache.stats();
  EXPECT_TRUE(cache.Discard(a));   // in the LZ4 tier
  EXPECT_FALSE(cache.Discard(a));  // gone already
  EXPECT_FALSE(cache.Discard(b));  // pinned by `held`
  EXPECT_FALSE(cache.Discard(c));  // never cached
  CacheStats s = cache.stats();
  EXPECT_EQ(s.discards, 1u);
  EXPECT_EQ(s.blocks, before.blocks - 1);
  EXPECT_LT(s.bytes, before.bytes);
  EXPECT_EQ(s.evictions, before.evictions);
  EXPECT_TRUE(Correct(b, held.raster()));
  held.Release();
  EXPECT_TRUE(cache.Discard(b));  // hot and no longer pinned
  // A discarded block read again is loaded again, with its own pixels.
  std::atomic<int> loads{0};
  BlockCache::Handle again = cache.Get(a, BlockWindow(a.bx, a.by), Fill(a, &loads));
  EXPECT_EQ(loads.load(), 1);
  EXPECT_TRUE(Correct(a, again.raster()));
  s = cache.stats();
  EXPECT_EQ(s.discards, 2u);
  EXPECT_LE(s.peak_bytes, 4 * kBlockBytes);
}

TEST(BlockCache, AllPinnedAndNoRoomIsAClearError) {
  BlockCache cache(2 * kBlockBytes, /*compress=*/false);
  const BlockKey a{0, 0, 0}, b{0, 1, 0}, c{0, 2, 0};
  BlockCache::Handle ha = cache.Get(a, BlockWindow(0, 0), Fill(a));
  BlockCache::Handle hb = cache.Get(b, BlockWindow(1, 0), Fill(b));
  try {
    cache.Get(c, BlockWindow(2, 0), Fill(c));
    FAIL() << "expected an error";
  } catch (const core::Error& e) {
    EXPECT_EQ(std::string(e.what()),
              "block cache budget of 33280 bytes is too small for the blocks in use at once "
              "(33280 bytes pinned); raise --memory-budget or lower --threads");
  }
  hb.Release();
  BlockCache::Handle hc = cache.Get(c, BlockWindow(2, 0), Fill(c));
  EXPECT_TRUE(Correct(c, hc.raster()));
}

TEST(BlockCache, LoaderFailureLeavesNoEntry) {
  BlockCache cache(4 * kBlockBytes);
  const BlockKey k{0, 0, 0};
  EXPECT_THROW(cache.Get(k, BlockWindow(0, 0),
                         [](core::Raster<float>&) { throw core::Error("disk on fire"); }),
               core::Error);
  EXPECT_EQ(cache.stats().bytes, 0u);
  BlockCache::Handle h = cache.Get(k, BlockWindow(0, 0), Fill(k));
  EXPECT_TRUE(Correct(k, h.raster()));
}

// One key, two windows: what a cache shared by two engines' sources gives (their source ids
// collide). Before, Get returned the other block and RasterSource::Read copied past its end
// (ASan: tests/stages/dsm/dsm_test.cc's memory-plan test, img_02's edge block read as img_01's).
TEST(BlockCache, OneKeyWithAnotherWindowIsAnError) {
  BlockCache cache(4 * kBlockBytes);
  const BlockKey k{0, 0, 0};
  BlockCache::Handle h = cache.Get(k, BlockWindow(0, 0), Fill(k));
  try {
    cache.Get(k, core::Window{0, 0, 40, kB}, Fill(k));
    FAIL() << "expected an error";
  } catch (const core::Error& e) {
    EXPECT_EQ(std::string(e.what()),
              "internal: block cache key (source 0, block 0,0) holds a 64 x 64 window, asked for "
              "40 x 64: one cache serves one set of sources");
  }
  h.Release();
  EXPECT_EQ(cache.stats().pinned_bytes, 0u);  // the failed request pinned nothing
  EXPECT_TRUE(Correct(k, cache.Get(k, BlockWindow(0, 0), Fill(k)).raster()));
}

// A compressed block that does not decode is an error for that request only: the block is not
// left pinned (before the fix it stayed pinned for good and every later request threw again), it
// is reloaded from its source on the next request, and the cache still evicts within its budget.
TEST(BlockCache, CorruptCompressedBlockIsUnpinnedAndReloaded) {
  const size_t budget = 3 * kBlockBytes;
  BlockCache cache(budget);
  std::atomic<int> loads{0};
  const BlockKey k0{0, 0, 0};
  cache.Get(k0, BlockWindow(0, 0), Fill(k0, &loads));
  // Three more decoded blocks than fit push k0 into the compressed tier.
  for (int64_t i = 1; i <= 3; ++i) {
    const BlockKey k{0, i, 0};
    cache.Get(k, BlockWindow(i, 0), Fill(k, &loads));
  }
  ASSERT_TRUE(BlockCacheTestPeer::CorruptCompressed(cache, k0));
  EXPECT_EQ(cache.stats().pinned_bytes, 0u);
  try {
    cache.Get(k0, BlockWindow(0, 0), Fill(k0, &loads));
    FAIL() << "a corrupt compressed block was returned";
  } catch (const core::Error& e) {
    EXPECT_STREQ(e.what(),
                 "internal: a compressed block of the block cache did not decode (source 0, "
                 "block 0,0); run again, and report it if it repeats");
  }
  EXPECT_EQ(cache.stats().pinned_bytes, 0u);
  const int loads_before = loads.load();
  {
    BlockCache::Handle h = cache.Get(k0, BlockWindow(0, 0), Fill(k0, &loads));
    EXPECT_TRUE(Correct(k0, h.raster()));
    EXPECT_EQ(loads.load(), loads_before + 1);  // from the source, not the damaged copy
    EXPECT_EQ(cache.stats().pinned_bytes, kBlockBytes);
  }
  for (int64_t i = 4; i < 20; ++i) {
    const BlockKey k{0, i, 1};
    BlockCache::Handle h = cache.Get(k, BlockWindow(i, 1), Fill(k, &loads));
    ASSERT_TRUE(Correct(k, h.raster()));
  }
  // The reloaded k0 was demoted again by the traffic: it is not stuck pinned.
  EXPECT_TRUE(BlockCacheTestPeer::Compressed(cache, k0));
  const CacheStats s = cache.stats();
  EXPECT_EQ(s.pinned_bytes, 0u);
  EXPECT_LE(s.peak_bytes, budget);
  EXPECT_EQ(s.evictions, 1u);  // the corrupt copy; the rest fits compressed
}

// Run under the tsan preset to check the locking; in release it checks contents and accounting.
TEST(BlockCache, ConcurrentAccessKeepsContentsAndBudget) {
  const size_t budget = 12 * kBlockBytes;
  BlockCache cache(budget);
  std::atomic<int> loads{0};
  std::atomic<int> bad{0};
  std::vector<std::thread> threads;
  for (int t = 0; t < 4; ++t) {
    threads.emplace_back([&, t] {
      std::mt19937 rng(100 + t);
      for (int i = 0; i < 1500; ++i) {
        const BlockKey k{t % 2, static_cast<int64_t>(rng() % 10), static_cast<int64_t>(rng() % 3)};
        BlockCache::Handle h = cache.Get(k, BlockWindow(k.bx, k.by), Fill(k, &loads));
        if (!Correct(k, h.raster())) ++bad;
      }
    });
  }
  for (auto& th : threads) th.join();
  const CacheStats s = cache.stats();
  EXPECT_EQ(bad.load(), 0);
  EXPECT_LE(s.peak_bytes, budget);
  EXPECT_EQ(s.hits + s.cold_hits + s.misses, 6000u);
  EXPECT_EQ(s.misses, static_cast<uint64_t>(loads.load()));  // one load per miss, never two
}

// Stress (the TSan target): 8 threads pin up to two blocks at once, hold them while others load,
// demote and evict in a budget of 19 blocks; a monitor samples the accounted bytes; the main
// thread keeps one block pinned throughout. Budget never exceeded, pinned blocks never move or
// change, one load per miss.
TEST(BlockCache, StressManyThreadsPinEvictWithinATinyBudget) {
  constexpr int kThreads = 8;
  const size_t budget = (2 * kThreads + 3) * kBlockBytes;
  BlockCache cache(budget);
  const BlockKey sentinel{7, 0, 0};
  BlockCache::Handle held = cache.Get(sentinel, BlockWindow(0, 0), Fill(sentinel));
  const float* held_data = held.raster().data();
  std::atomic<int> loads{1}, bad{0}, moved{0}, discarded{0};
  std::atomic<bool> done{false};
  std::atomic<size_t> max_seen{0};
  std::thread monitor([&] {
    while (!done.load()) {
      const size_t b = cache.stats().bytes;
      size_t prev = max_seen.load();
      while (b > prev && !max_seen.compare_exchange_weak(prev, b)) {
      }
      std::this_thread::yield();
    }
  });
  std::vector<std::thread> threads;
  for (int t = 0; t < kThreads; ++t) {
    threads.emplace_back([&, t] {
      std::mt19937 rng(1000 + t);
      for (int i = 0; i < 400; ++i) {
        // 3 sources x 8 x 4 blocks = 96 distinct blocks for 19 blocks of room.
        auto key = [&] {
          return BlockKey{static_cast<int>(rng() % 3), static_cast<int64_t>(rng() % 8),
                          static_cast<int64_t>(rng() % 4)};
        };
        const BlockKey k1 = key();
        BlockCache::Handle h1 = cache.Get(k1, BlockWindow(k1.bx, k1.by), Fill(k1, &loads));
        const float* p1 = h1.raster().data();
        if (rng() % 2) {  // a second pin while the first is held (a window spanning two blocks)
          const BlockKey k2 = key();
          BlockCache::Handle h2 = cache.Get(k2, BlockWindow(k2.bx, k2.by), Fill(k2, &loads));
          if (!Correct(k2, h2.raster())) ++bad;
          std::this_thread::yield();
        }
        if (h1.raster().data() != p1) ++moved;
        if (!Correct(k1, h1.raster())) ++bad;
        // Discards beside the pins (the engine drops dead blocks while other tiles read): a
        // pinned block never goes, an unpinned one may.
        if (cache.Discard(k1) || cache.Discard(sentinel)) ++bad;
        if (rng() % 4 == 0 && cache.Discard(key())) ++discarded;
      }
    });
  }
  for (auto& th : threads) th.join();
  done = true;
  monitor.join();
  const CacheStats s = cache.stats();
  EXPECT_EQ(bad.load(), 0);
  EXPECT_EQ(moved.load(), 0);
  EXPECT_LE(s.peak_bytes, budget);
  EXPECT_LE(max_seen.load(), budget);
  EXPECT_EQ(s.misses, static_cast<uint64_t>(loads.load()));
  EXPECT_GT(s.evictions + s.demotions, 100u);  // the budget really was tight
  EXPECT_EQ(s.discards, static_cast<uint64_t>(discarded.load()));
  EXPECT_GT(discarded.load(), 0);
  // The block pinned by the main thread all along is untouched and still resident.
  EXPECT_EQ(held.raster().data(), held_data);
  EXPECT_TRUE(Correct(sentinel, held.raster()));
  std::atomic<int> reloads{0};
  cache.Get(sentinel, BlockWindow(0, 0), Fill(sentinel, &reloads));
  EXPECT_EQ(reloads.load(), 0);
}

}  // namespace
}  // namespace sat2dsm::tiling
