// The benchmarks' correctness on the tiny model: the aggregation kernels agree, bfloat16 stays
// near float32, the query protocol solves its planted scene (their timings are not checked:
// benchmarks are never timed tests).
#include <gtest/gtest.h>

#include "data/core/check.h"
#include "infer/bench/bench.h"
#include "infer/bench/confidence_bench.h"
#include "infer/bench/profile.h"
#include "infer/bench/query_bench.h"

#include <torch/torch.h>

#include <map>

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
  EXPECT_GT(r.peak_rss_bytes, 0);
  EXPECT_LT(r.aggregation_max_abs_diff, 1e-4);
  EXPECT_NE(FormatReport(r).find("images/s"), std::string::npos);
  o.size = 50;
  EXPECT_THROW(RunBench(o), rim::Error);
}

TEST(Bench, Bfloat16ReportsItsDistanceToFloat32) {
  BenchOptions o;
  o.model = "tiny";
  o.size = 56;
  o.batches = {2};
  o.runs = 1;
  o.warmup = 0;
  o.compare_aggregation = false;
  o.precision = Precision::kBFloat16;
  const BenchReport r = RunBench(o);
  EXPECT_EQ(r.precision, "bf16");
  EXPECT_GT(r.min_cosine_to_fp32, 0.999) << "the docs claim bf16 descriptors within cosine 0.999";
  EXPECT_LT(r.min_cosine_to_fp32, 1.0 + 1e-6);
}

// The per-query latency protocol on tiny models: its synthetic candidates are a consistent
// two-view geometry, so the pipeline it times must find that geometry (dual-softmax matches, a
// USAC-MAGSAC fundamental matrix with most of the planted inliers, a PnP pose on every query).
TEST(Bench, QueryLatencyProtocolSolvesItsSyntheticScene) {
  QueryBenchOptions o;
  o.preset = "tiny";
  o.size = 112;
  o.num_keypoints = 300;
  o.views = 50;
  o.ks = {1, 3};
  o.warmup = 0;
  o.queries = 2;
  const QueryBenchReport r = RunQueryBench(o);
  ASSERT_EQ(r.rows.size(), 4u);  // rim and separate, two Ks each
  for (const auto& row : r.rows) {
    SCOPED_TRACE(row.path + " K=" + std::to_string(row.k));
    EXPECT_GT(row.encode_ms, 0);
    EXPECT_GT(row.matching_ms, 0);
    EXPECT_GE(row.total_ms, row.encode_ms + row.retrieval_ms);
    // The top-1 candidate shows half of the 300 keypoints (less those leaving its image; the
    // tiny descriptors are short, so the dual softmax keeps fewer than at 256-d), and nearly all
    // its matches are planted ones: the fundamental matrix keeps most of them.
    EXPECT_GT(row.matches, 40);
    EXPECT_GT(row.inliers, 0.75 * row.matches);
    EXPECT_LE(row.inliers, row.matches);
    EXPECT_TRUE(row.pose_ok);
    // The paper protocol leaves out the input preparation and the PnP: with two timed queries the
    // total's median is their mean, so the paper figure is below it by at least the PnP time.
    EXPECT_EQ(row.queries, 2);
    EXPECT_GT(row.paper_ms, 0);
    EXPECT_GT(row.preprocess_ms, 0);  // the resize, timed inside the encode
    EXPECT_LT(row.preprocess_ms, row.encode_ms);
    EXPECT_LT(row.paper_ms, row.total_ms);
    EXPECT_GE(row.paper_ms, row.retrieval_ms + row.matching_ms);
  }
  const std::string table = FormatQueryBenchReport(r);
  EXPECT_NE(table.find("separate / rim"), std::string::npos);
  EXPECT_NE(table.find("paper protocol"), std::string::npos) << table;
  EXPECT_NE(table.find("after 0 warm-up queries, 2 timed"), std::string::npos) << table;
  o.ks = {60};  // more candidates than views
  EXPECT_THROW(RunQueryBench(o), rim::Error);
  o.ks = {1};
  o.preset = "huge";
  EXPECT_THROW(RunQueryBench(o), rim::Error);
}

// rim bench --confidence runs and reports every step (its timings are never checked).
TEST(ConfidenceBench, RunsAndReportsEveryStep) {
  ConfidenceBenchOptions o;
  o.queries = 50;
  o.runs = 2;
  o.warmup = 5;
  o.views = 100;
  const ConfidenceBenchReport r = RunConfidenceBench(o);
  EXPECT_EQ(r.queries, 50);
  EXPECT_EQ(r.runs, 2);
  EXPECT_GE(r.isotonic_breakpoints, 1);
  for (double v : {r.bbox_us, r.features_us, r.probability_us, r.total_us, r.median_us, r.p99_us})
    EXPECT_TRUE(std::isfinite(v) && v >= 0) << v;
  EXPECT_LE(r.median_us, r.max_us);
  const std::string table = FormatConfidenceBenchReport(r);
  EXPECT_NE(table.find("ExtractConfidenceFeatures"), std::string::npos) << table;
  EXPECT_NE(table.find("Calibration::Probability"), std::string::npos) << table;
  o.calibration_queries = 10;  // too few to fit a calibration
  EXPECT_THROW(RunConfidenceBench(o), rim::Error);
}

// The profile of the tiny RIM model at 56 px: every stage the networks mark is found, nested
// where it runs, counted once per block, and the FLOPs LibTorch counts for the ViT's MLPs agree
// with the hand count (2 blocks x 2 products of 17 tokens x 64 x 256, 2 FLOPs a multiply-add).
TEST(Profile, TinyModelStagesNestAndCountTheirWork) {
  ProfileOptions o;
  o.preset = "tiny";
  o.size = 56;
  o.num_keypoints = 32;
  o.warmup = 0;
  o.runs = 2;
  o.gemm_size = 64;
  const ProfileReport r = RunProfile(o);
  std::map<std::string, ProfileRow> by;
  for (const ProfileRow& row : r.stages) by[row.name] = row;
  for (const char* stage :
       {"dinov2", "dinov2/patch_embed", "dinov2/attention", "dinov2/mlp", "salad", "vgg", "decoder",
        "detector", "detector/vgg", "top_k", "sample_descriptors"})
    EXPECT_TRUE(by.count(stage)) << stage << " missing from\n" << FormatProfileReport(r);
  EXPECT_EQ(by["dinov2/attention"].calls, 2);  // per pass: one per block
  EXPECT_EQ(by["dinov2/mlp"].depth, 1);
  const double mlp_flops = 2.0 * 2 * (2.0 * 17 * 64 * 256);
  EXPECT_NEAR(by["dinov2/mlp"].gflop * 1e9 / mlp_flops, 1.0, 0.02);
  // Nested stages lie within their parents; the top-level stages within the whole pass.
  EXPECT_LE(by["dinov2/mlp"].ms + by["dinov2/attention"].ms, by["dinov2"].ms);
  EXPECT_LE(by["dinov2/mlp"].gflop + by["dinov2/attention"].gflop, by["dinov2"].gflop + 1e-12);
  double top = 0;
  for (const ProfileRow& row : r.stages)
    if (row.depth == 0) top += row.ms;
  EXPECT_LE(top, r.total_ms);
  EXPECT_GT(r.total_gflop, by["dinov2"].gflop);
  ASSERT_EQ(r.machine.size(), 4u);  // fp32 / bf16 GEMM and convolution
  for (const MachineFigure& m : r.machine) EXPECT_GT(m.gflop_per_s, 0) << m.what;
  EXPECT_NE(FormatProfileReport(r).find("of GEMM"), std::string::npos);
  // Under bf16 autocast the same work is counted once (autocast re-dispatches each product: the
  // wrapper and the product are two nested operators).
  o.precision = Precision::kBFloat16;
  const ProfileReport b = RunProfile(o);
  EXPECT_EQ(b.precision, "bf16");
  EXPECT_EQ(b.gemm_gflop_per_s, b.machine[1].gflop_per_s);  // measured against the bf16 GEMM
  EXPECT_NEAR(b.total_gflop / r.total_gflop, 1.0, 0.02);
  for (const ProfileRow& row : b.stages) {
    if (row.name == "dinov2/mlp") {
      EXPECT_NEAR(row.gflop * 1e9 / mlp_flops, 1.0, 0.02);
    }
  }
  o.size = 50;
  EXPECT_THROW(RunProfile(o), rim::Error);
}

}  // namespace
}  // namespace rim::bench
