// The benchmark runs end to end on the tiny model (its numbers are not checked: benchmarks are
// never timed tests).
#include <gtest/gtest.h>

#include "data/core/check.h"
#include "infer/bench/bench.h"

namespace rim::bench {
namespace {

TEST(Bench, TinyModelReport) {
  BenchOptions o;
  o.model = "tiny";
  o.size = 56;
  o.batches = {1, 2};
  o.runs = 1;
  o.warmup = 0;
  o.aggregation_batch = 2;
  BenchReport r = RunBench(o);
  ASSERT_EQ(r.timings.size(), 2u);
  EXPECT_EQ(r.timings[1].batch, 2);
  EXPECT_GT(r.timings[0].images_per_s, 0);
  EXPECT_GT(r.peak_rss_bytes, 0);
  EXPECT_LT(r.aggregation_max_abs_diff, 1e-4);
  EXPECT_NE(FormatReport(r).find("images/s"), std::string::npos);
  o.size = 50;
  EXPECT_THROW(RunBench(o), rim::Error);
}

}  // namespace
}  // namespace rim::bench
