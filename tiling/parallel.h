// Parallel loops on oneTBB with their ordering stated to ThreadSanitizer: Debian's libtbb is not
// instrumented, so TSan sees none of the synchronisation inside it (see also .ci/tsan.supp).
#pragma once

#include <oneapi/tbb/parallel_for.h>

#include <cstddef>

#if defined(__SANITIZE_THREAD__)
#include <sanitizer/tsan_interface.h>
#endif

namespace sat2dsm::tiling {

// TSan annotations (no-ops in other builds): whatever a thread did before TsanRelease(p) happens
// before whatever a thread does after a later TsanAcquire(p).
inline void TsanRelease(const void* p) {
#if defined(__SANITIZE_THREAD__)
  __tsan_release(const_cast<void*>(p));
#else
  (void)p;
#endif
}
inline void TsanAcquire(const void* p) {
#if defined(__SANITIZE_THREAD__)
  __tsan_acquire(const_cast<void*>(p));
#else
  (void)p;
#endif
}

// Releases p when it goes out of scope, an exception included.
class TsanReleaseAtExit {
 public:
  explicit TsanReleaseAtExit(const void* p) : p_(p) {}
  ~TsanReleaseAtExit() { TsanRelease(p_); }
  TsanReleaseAtExit(const TsanReleaseAtExit&) = delete;
  TsanReleaseAtExit& operator=(const TsanReleaseAtExit&) = delete;

 private:
  const void* p_;
};

// tbb::parallel_for over i = 0..n-1 in the current task arena, telling TSan exactly what oneTBB
// guarantees and nothing more: what the caller did before happens before each body(i), and each
// body(i), one that throws included, before the return. The bodies are not ordered with each
// other by this, so a race between two of them is still reported.
template <class Body>
void ParallelFor(size_t n, const Body& body) {
  // oneTBB hands the workers a reference to `task`. Its own address is the start's: releasing it
  // makes it escape, so the compiler finishes building it before the release (with a separate
  // address it may not, and the workers' first reads of it were reported).
  struct Task {
    const Body& body;
    const char* done;
    void operator()(size_t i) const {
      TsanAcquire(this);
      const TsanReleaseAtExit finished(done);
      body(i);
    }
  };
  struct AcquireAtExit {
    const void* p;
    ~AcquireAtExit() { TsanAcquire(p); }
  };
  const char done = 0;                // an address for TSan's clock
  const AcquireAtExit joined{&done};  // also when a body threw and parallel_for rethrows it
  const Task task{body, &done};
  TsanRelease(&task);
  tbb::parallel_for(size_t{0}, n, task);
}

}  // namespace sat2dsm::tiling
