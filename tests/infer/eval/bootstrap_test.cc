// Bootstrap intervals against hand computations (explicit draws), the seeded draws, the normal
// approximation of a binomial rate, and the report's statistics on hand-made records.
#include "infer/eval/bootstrap.h"

#include <gtest/gtest.h>

#include <cmath>
#include <nlohmann/json.hpp>

#include "data/core/check.h"
#include "infer/eval/localization.h"
#include "infer/eval/plots.h"

namespace rim::eval {
namespace {

TEST(Bootstrap, QuantileInterpolatesBetweenOrderStatistics) {
  EXPECT_DOUBLE_EQ(Quantile({4, 1, 3, 2}, 0.5), 2.5);
  EXPECT_DOUBLE_EQ(Quantile({4, 1, 3, 2}, 0.25), 1.75);
  EXPECT_DOUBLE_EQ(Quantile({4, 1, 3, 2}, 0.0), 1.0);
  EXPECT_DOUBLE_EQ(Quantile({4, 1, 3, 2}, 1.0), 4.0);
  EXPECT_DOUBLE_EQ(Quantile({7}, 0.3), 7.0);
  EXPECT_TRUE(std::isnan(Quantile({}, 0.5)));
}

TEST(Bootstrap, RateOverExplicitDrawsIsCountedByHand) {
  // Resampled rates 1, 0.5, 0, 0.5; the 25 % / 75 % quantiles of {0, .5, .5, 1}: 0.375, 0.625.
  const std::vector<std::vector<uint32_t>> draws = {{0, 0}, {0, 1}, {1, 1}, {1, 0}};
  const Interval i = BootstrapRate({1, 0}, draws, 0.5);
  EXPECT_DOUBLE_EQ(i.value, 0.5);
  EXPECT_DOUBLE_EQ(i.lo, 0.375);
  EXPECT_DOUBLE_EQ(i.hi, 0.625);
}

TEST(Bootstrap, PairedDifferenceCountsOnlyDiscordantQueries) {
  // b - a per query: 0, 1, 0. Draws: {0,1,2} -> 1/3, {1,1,1} -> 1, {2,2,2} -> 0.
  const std::vector<std::vector<uint32_t>> draws = {{0, 1, 2}, {1, 1, 1}, {2, 2, 2}};
  const Interval d = PairedBootstrapDifference({1, 0, 0}, {1, 1, 0}, draws, 0.5);
  EXPECT_DOUBLE_EQ(d.value, 1.0 / 3);
  EXPECT_DOUBLE_EQ(d.lo, 1.0 / 6);
  EXPECT_DOUBLE_EQ(d.hi, 2.0 / 3);
  // Identical sides: every resample's difference is 0.
  const Interval same = PairedBootstrapDifference({1, 0, 1}, {1, 0, 1}, draws, 0.95);
  EXPECT_EQ(same.value, 0);
  EXPECT_EQ(same.lo, 0);
  EXPECT_EQ(same.hi, 0);
  EXPECT_THROW(PairedBootstrapDifference({1}, {1, 0}, draws, 0.95), std::exception);
}

TEST(Bootstrap, DrawsAreSeededAndInRange) {
  BootstrapOptions o;
  o.resamples = 50;
  const auto a = BootstrapDraws(17, o), b = BootstrapDraws(17, o);
  EXPECT_EQ(a, b);
  o.seed = 1;
  EXPECT_NE(BootstrapDraws(17, o), a);
  ASSERT_EQ(a.size(), 50u);
  for (const auto& d : a) {
    ASSERT_EQ(d.size(), 17u);
    for (uint32_t i : d) EXPECT_LT(i, 17u);
  }
  o.resamples = 0;
  EXPECT_THROW(BootstrapDraws(5, o), std::exception);
  o.resamples = 10;
  o.level = 1.0;
  EXPECT_THROW(BootstrapDraws(5, o), std::exception);
}

TEST(Bootstrap, BinomialRateMatchesTheNormalApproximation) {
  // 40 of 160 queries: standard error sqrt(0.25 * 0.75 / 160) = 0.0342, so the 95 % interval is
  // about 0.25 -+ 0.067 (the percentile bootstrap of a rate is within a point of it here).
  std::vector<uint8_t> hits(160, 0);
  for (int i = 0; i < 160; i += 4) hits[i] = 1;
  BootstrapOptions o;
  const Interval i = BootstrapRate(hits, BootstrapDraws(hits.size(), o), o.level);
  EXPECT_DOUBLE_EQ(i.value, 0.25);
  EXPECT_NEAR(i.lo, 0.25 - 1.96 * 0.0342, 0.012);
  EXPECT_NEAR(i.hi, 0.25 + 1.96 * 0.0342, 0.012);
}

// Four queries at the origin: q0 re-ranking brings a 30 m Top-1 to 10 m (XY R@1 at 25 m gained);
// q1 60 m in both orders; q2 10 m in both; q3 100 m in both. q0 and q2 are posed within 5 m / 5°.
std::vector<PoseRecord> Records() {
  std::vector<PoseRecord> r(4);
  for (int i = 0; i < 4; ++i) r[i].id = "q" + std::to_string(i);
  r[0].retrieved_enu = {{30, 0, 0}};
  r[0].reranked_enu = {{10, 0, 0}};
  r[1].retrieved_enu = r[1].reranked_enu = {{60, 0, 0}};
  r[2].retrieved_enu = r[2].reranked_enu = {{10, 0, 0}};
  r[3].retrieved_enu = r[3].reranked_enu = {{100, 0, 0}};
  r[0].ok = r[2].ok = true;
  r[0].estimate_enu = {1, 0, 0};
  r[2].estimate_enu = {0, 2, 0};
  return r;
}

TEST(Bootstrap, ReportStatisticsPerPipelineAndPaired) {
  RecallOptions ro;
  ro.ks = {1};
  ro.radii_m = {25};
  EvalReport a, b;
  a.title = "a";
  b.title = "b";
  a.recall = b.recall = ro;
  a.metrics = ComputeLocalizationMetrics(Records(), ro);
  std::vector<PoseRecord> worse = Records();
  worse[2].ok = false;  // b loses q2's pose
  b.metrics = ComputeLocalizationMetrics(worse, ro);
  const nlohmann::json st = ReportStatistics({a, b});
  EXPECT_EQ(st["resamples"], kReportResamples);
  const auto& pa = st["pipelines"]["a"];
  EXPECT_DOUBLE_EQ(pa["retrieval_recall"]["R@1/25m/xy"]["value"].get<double>(), 0.25);
  EXPECT_DOUBLE_EQ(pa["reranked_recall"]["R@1/25m/xy"]["value"].get<double>(), 0.5);
  const auto& gain = pa["reranking_gain"]["R@1/25m/xy"];
  EXPECT_DOUBLE_EQ(gain["value"].get<double>(), 0.25);
  // One discordant query of four, always in the gaining direction: no resample goes below 0,
  // and a resample holds it at most 4 times.
  EXPECT_GE(gain["lo"].get<double>(), 0.0);
  EXPECT_LE(gain["hi"].get<double>(), 1.0);
  EXPECT_DOUBLE_EQ(pa["joint_recall"]["5m/5deg"]["value"].get<double>(), 0.5);
  ASSERT_EQ(st["comparisons"].size(), 1u);
  const auto& c = st["comparisons"][0];
  EXPECT_EQ(c["a"], "a");
  EXPECT_EQ(c["b"], "b");
  EXPECT_DOUBLE_EQ(c["joint_recall"]["5m/5deg"]["value"].get<double>(), -0.25);
  EXPECT_LE(c["joint_recall"]["5m/5deg"]["hi"].get<double>(), 0.0);
  // Other queries: no paired comparison.
  std::vector<PoseRecord> other = Records();
  other[0].id = "x";
  b.metrics = ComputeLocalizationMetrics(other, ro);
  EXPECT_TRUE(ReportStatistics({a, b})["comparisons"].empty());
  // The report's markdown carries the intervals.
  EXPECT_NE(ReportMarkdown({a, b}).find("## Statistics (95 % bootstrap intervals"),
            std::string::npos);
}

// The adaptation study's comparison (rim eval-retrieval): each model's rate and the paired
// difference of each consecutive pair, computed with the report's draws (the same numbers as
// BootstrapRate / PairedBootstrapDifference over BootstrapDraws(n, seed 0, 1000 resamples)).
TEST(Bootstrap, RecallComparisonOfConsecutiveModelsIsPaired) {
  const std::vector<uint8_t> start = {0, 0, 1, 0, 1, 0, 0, 1, 0, 0};
  std::vector<uint8_t> stage1 = start, stage2 = start;
  stage1[0] = 1;  // Stage 1 finds one more query and loses none
  stage2[0] = 1;
  stage2[1] = 1;  // Stage 2 one more again ...
  stage2[2] = 0;  // ... and loses one: the same rate as Stage 1, two discordant queries
  const std::vector<uint8_t> all(10, 1);
  const std::vector<RecallRun> runs = {{"start", {{"R@1/25m/3d", start}, {"R@5/25m/3d", all}}},
                                       {"stage1", {{"R@1/25m/3d", stage1}, {"R@5/25m/3d", all}}},
                                       {"stage2", {{"R@1/25m/3d", stage2}, {"R@5/25m/3d", all}}}};
  const nlohmann::json c = RecallComparison(runs);
  EXPECT_EQ(c["queries"], 10);
  EXPECT_EQ(c["resamples"], kReportResamples);
  ASSERT_EQ(c["models"].size(), 3u);
  EXPECT_EQ(c["models"][1]["label"], "stage1");
  EXPECT_DOUBLE_EQ(c["models"][0]["recall"]["R@1/25m/3d"]["value"].get<double>(), 0.3);
  EXPECT_DOUBLE_EQ(c["models"][1]["recall"]["R@1/25m/3d"]["value"].get<double>(), 0.4);
  ASSERT_EQ(c["differences"].size(), 2u);
  const auto& d1 = c["differences"][0];
  EXPECT_EQ(d1["a"], "start");
  EXPECT_EQ(d1["b"], "stage1");
  const auto& r1 = d1["recall"]["R@1/25m/3d"];
  EXPECT_DOUBLE_EQ(r1["value"].get<double>(), 0.1);
  // One discordant query, in Stage 1's favour: no resample goes below 0 (an unpaired interval
  // of two rates of 0.3 and 0.4 over 10 queries would reach far below).
  EXPECT_GE(r1["lo"].get<double>(), 0.0);
  const auto& r2 = c["differences"][1]["recall"]["R@1/25m/3d"];
  EXPECT_DOUBLE_EQ(r2["value"].get<double>(), 0.0);
  EXPECT_LT(r2["lo"].get<double>(), 0.0);
  EXPECT_GT(r2["hi"].get<double>(), 0.0);
  // Concordant everywhere: the difference is exactly 0 on every resample.
  const auto& same = c["differences"][1]["recall"]["R@5/25m/3d"];
  EXPECT_EQ(same["lo"].get<double>(), 0.0);
  EXPECT_EQ(same["hi"].get<double>(), 0.0);
  // The same numbers as the bootstrap functions on the report's draws.
  BootstrapOptions bo;
  bo.resamples = kReportResamples;
  const auto draws = BootstrapDraws(10, bo);
  const Interval rate = BootstrapRate(stage1, draws, bo.level);
  EXPECT_DOUBLE_EQ(c["models"][1]["recall"]["R@1/25m/3d"]["lo"].get<double>(), rate.lo);
  EXPECT_DOUBLE_EQ(c["models"][1]["recall"]["R@1/25m/3d"]["hi"].get<double>(), rate.hi);
  const Interval diff = PairedBootstrapDifference(stage1, stage2, draws, bo.level);
  EXPECT_DOUBLE_EQ(r2["lo"].get<double>(), diff.lo);
  EXPECT_DOUBLE_EQ(r2["hi"].get<double>(), diff.hi);
  // By hand: the paired differences stage2 - stage1 per query are +1 (q1), -1 (q2), 0 elsewhere;
  // each resample's mean is (#q1 - #q2) / 10, so every bound is a multiple of 0.1 in [-0.5, 0.5]
  // symmetric about 0 up to the draws.
  EXPECT_NEAR(std::round(diff.lo * 10), diff.lo * 10, 1e-9);
  EXPECT_GE(diff.lo, -0.5);
  EXPECT_LE(diff.hi, 0.5);
  // The tables name the differences; XY before 3D, by radius, then K.
  const std::string md = RecallComparisonMarkdown(c);
  EXPECT_NE(md.find("| stage1 − start | +10.0 ["), std::string::npos) << md;
  EXPECT_NE(md.find("| stage2 − stage1 | +0.0 ["), std::string::npos) << md;
  EXPECT_LT(md.find("R@1/25m/3d"), md.find("R@5/25m/3d"));
  // Models over other queries or keys are refused.
  std::vector<RecallRun> bad = runs;
  bad[2].hits["R@1/25m/3d"].pop_back();
  EXPECT_THROW(RecallComparison(bad), rim::Error);
  bad = runs;
  bad[1].hits.erase("R@5/25m/3d");
  EXPECT_THROW(RecallComparison(bad), rim::Error);
}

// A calibrated run's confidence evaluation reaches report.json, report.md and the figure; a run
// without one has none of them.
TEST(Report, ConfidenceSectionOnlyWhenCalibrated) {
  RecallOptions ro;
  ro.ks = {1};
  ro.radii_m = {25};
  EvalReport a;
  a.title = "rim";
  a.recall = ro;
  a.metrics = ComputeLocalizationMetrics(Records(), ro);
  EXPECT_EQ(ReportJson({a})["reports"][0].count("confidence"), 0u);
  EXPECT_EQ(ReportMarkdown({a}).find("## Confidence"), std::string::npos);
  EXPECT_THROW(ConfidenceFigureScript({a}, "/tmp/c.png"), std::exception);
  ConfidenceScoreRow row;
  row.score = "confidence";
  row.auc = 0.75;
  row.at_25 = 1.0;
  row.at_50 = 0.5;
  row.base_rate = 0.5;
  row.ece = 0.125;
  row.brier = 0.2;
  row.coverage = {0.25, 0.5, 0.75, 1.0};
  row.precision = {1.0, 1.0, 2.0 / 3, 0.5};
  a.confidence.rows.push_back(row);
  a.confidence.reliability.push_back({4, 0.4, 0.5});
  a.confidence.queries = 4;
  const nlohmann::json j = ReportJson({a})["reports"][0]["confidence"];
  EXPECT_EQ(j["queries"], 4);
  EXPECT_DOUBLE_EQ(j["scores"][0]["precision_at_25"].get<double>(), 1.0);
  EXPECT_DOUBLE_EQ(j["scores"][0]["ece"].get<double>(), 0.125);
  EXPECT_EQ(j["scores"][0]["precision"].size(), 4u);
  EXPECT_DOUBLE_EQ(j["reliability"][0]["fraction_correct"].get<double>(), 0.5);
  const std::string md = ReportMarkdown({a});
  EXPECT_NE(md.find("| rim | confidence | 0.750 | 1.000 | 0.500 | 0.500 | 0.125 | 0.200 |"),
            std::string::npos)
      << md;
  const std::string gp = ConfidenceFigureScript({a}, "/tmp/c.png");
  EXPECT_NE(gp.find("reliability"), std::string::npos);
  EXPECT_NE(gp.find("75 66.6667"), std::string::npos) << gp;  // a point of the curve, in %
}

}  // namespace
}  // namespace rim::eval
