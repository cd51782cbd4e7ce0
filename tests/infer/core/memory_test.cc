// Process memory (infer/core/memory.h): touching a buffer raises the resident set and its peak by
// its size; resetting the peak after freeing it brings the peak back down to the resident set.
#include "infer/core/memory.h"

#include <gtest/gtest.h>

#include <cstring>
#include <memory>

namespace rim {
namespace {

TEST(Memory, PeakFollowsATouchedBufferAndResetsToTheResidentSet) {
  constexpr int64_t kBytes = int64_t{256} << 20;  // 256 MiB, far above the allocator's noise
  const int64_t rss0 = RssBytes();
  ASSERT_GT(rss0, 0) << "VmRSS unreadable";
  EXPECT_GE(PeakRssBytes(), rss0);
  if (!ResetPeakRss()) GTEST_SKIP() << "/proc/self/clear_refs not writable here";
  {
    std::unique_ptr<char[]> buffer(new char[kBytes]);
    std::memset(buffer.get(), 1, kBytes);  // touched: resident
    EXPECT_GE(RssBytes(), rss0 + kBytes * 9 / 10);
    EXPECT_GE(PeakRssBytes(), rss0 + kBytes * 9 / 10);
  }
  ReleaseFreeMemory();
  const int64_t rss1 = RssBytes();
  EXPECT_LT(rss1, rss0 + kBytes / 2) << "the freed buffer stayed resident";
  const int64_t peak_before_reset = PeakRssBytes();
  ASSERT_TRUE(ResetPeakRss());
  const int64_t peak = PeakRssBytes();
  EXPECT_LT(peak, peak_before_reset - kBytes / 2);
  EXPECT_LT(peak, RssBytes() + (int64_t{16} << 20));
}

}  // namespace
}  // namespace rim
