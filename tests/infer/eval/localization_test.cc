// Localization metrics on hand-made records (counted by hand), the report files and plots.
#include "infer/eval/localization.h"

#include <gtest/gtest.h>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <cmath>
#include <filesystem>
#include <nlohmann/json.hpp>

#include "data/core/fs.h"
#include "tests/test_util.h"

namespace rim::eval {
namespace {

Eigen::Quaterniond Yaw(double deg) { return Eigen::Quaterniond(Eigen::AngleAxisd(deg * M_PI / 180, Eigen::Vector3d::UnitZ())); }

// Four queries at the origin:
//   q0: retrieval top-1 30 m away (XY 30), re-ranked top-1 10 m away; pose 2 m / 1 deg off
//   q1: both orders 60 m away first, 20 m second; pose 4 m (XY 3 m) / 4 deg off
//   q2: PnP failure; candidates at 10 m (3D 40 m: 39 m higher)
//   q3: pose 20 m / 30 deg off; candidates 100 m away
std::vector<PoseRecord> Records() {
  std::vector<PoseRecord> r(4);
  for (int i = 0; i < 4; ++i) r[i].id = "q" + std::to_string(i);
  r[0].retrieved_enu = {{30, 0, 0}, {10, 0, 0}};
  r[0].reranked_enu = {{10, 0, 0}, {30, 0, 0}};
  r[0].ok = true;
  r[0].estimate_enu = {0, 2, 0};
  r[0].estimate_rotation = Yaw(1);
  r[1].retrieved_enu = r[1].reranked_enu = {{60, 0, 0}, {20, 0, 0}};
  r[1].ok = true;
  r[1].estimate_enu = {3, 0, std::sqrt(7.0)};  // |d| = 4, XY 3
  r[1].estimate_rotation = Yaw(4);
  r[2].retrieved_enu = r[2].reranked_enu = {{10, 0, 39}};
  r[3].retrieved_enu = r[3].reranked_enu = {{100, 0, 0}};
  r[3].ok = true;
  r[3].estimate_enu = {20, 0, 0};
  r[3].estimate_rotation = Yaw(30);
  return r;
}

TEST(LocalizationMetrics, HandCounted) {
  RecallOptions o;
  o.ks = {1, 2};
  o.radii_m = {25, 50};
  const LocalizationMetrics m = ComputeLocalizationMetrics(Records(), o);
  EXPECT_EQ(m.queries, 4);
  EXPECT_EQ(m.finite, 3);
  EXPECT_DOUBLE_EQ(m.solver_return, 0.75);
  // Retrieval R@1/25m: none in 3D (q2's 10 m is 40.3 m in 3D), q2 in XY.
  EXPECT_DOUBLE_EQ(m.retrieval.at("R@1/25m/3d"), 0.0);
  EXPECT_DOUBLE_EQ(m.retrieval.at("R@1/25m/xy"), 0.25);
  EXPECT_DOUBLE_EQ(m.retrieval.at("R@2/25m/3d"), 0.5);   // q0 (10 m), q1 (20 m)
  EXPECT_DOUBLE_EQ(m.retrieval.at("R@1/50m/3d"), 0.5);   // q0 (30 m), q2 (40.3 m)
  // Re-ranking moves q0's 10 m view first.
  EXPECT_DOUBLE_EQ(m.reranked.at("R@1/25m/3d"), 0.25);
  EXPECT_DOUBLE_EQ(m.reranked.at("R@1/25m/xy"), 0.5);
  // Medians over the three finite returns: 3D {2, 4, 20}, XY {2, 3, 20}, rotation {1, 4, 30}.
  EXPECT_NEAR(m.median_3d_m, 4.0, 1e-9);
  EXPECT_NEAR(m.median_xy_m, 3.0, 1e-9);
  EXPECT_NEAR(m.median_rotation_deg, 4.0, 1e-9);
  // Joint recall over all four queries: 5 m/5 deg q0, q1; 3 m/3 deg q0 only.
  EXPECT_DOUBLE_EQ(m.joint.at("5m/5deg"), 0.5);
  EXPECT_DOUBLE_EQ(m.joint.at("3m/3deg"), 0.25);
}

TEST(Latency, MediansPerStage) {
  const LatencySummary s = SummarizeLatency(5, {{1, 2, 3, 4, 5}, {3, 2, 1, 4, 5}, {2, 2, 2, 10, 0}});
  EXPECT_EQ(s.k, 5);
  EXPECT_DOUBLE_EQ(s.median.encode, 2);
  EXPECT_DOUBLE_EQ(s.median.matching, 2);
  EXPECT_DOUBLE_EQ(s.median.verification, 4);
  EXPECT_DOUBLE_EQ(s.median_total, 15);  // totals 15, 15, 16
  EXPECT_DOUBLE_EQ(Median({4, 1, 3, 2}), 2.5);
  EXPECT_TRUE(std::isnan(Median({})));
}

TEST(Report, WritesJsonMarkdownAndPlots) {
  EvalReport a;
  a.title = "sift";
  a.metrics = ComputeLocalizationMetrics(Records(), a.recall);
  for (int k : {5, 10, 20}) a.latency.push_back(SummarizeLatency(k, {{10, 1, 2.0 * k, 0.5 * k, 3}}));
  EvalReport b = a;
  b.title = "rim";
  const std::string dir = test::MakeTempDir("report");
  WriteReport({a, b}, dir);
  const auto j = nlohmann::json::parse(ReadFileToString(dir + "/report.json"));
  ASSERT_EQ(j["reports"].size(), 2u);
  EXPECT_DOUBLE_EQ(j["reports"][0]["metrics"]["pnp_solver_return"].get<double>(), 0.75);
  EXPECT_DOUBLE_EQ(j["reports"][1]["latency"][2]["median_ms"]["matching"].get<double>(), 40.0);
  const std::string md = ReadFileToString(dir + "/report.md");
  EXPECT_NE(md.find("| sift | re-ranked |"), std::string::npos) << md;
  EXPECT_NE(md.find("| rim | 75.00 |"), std::string::npos) << md;  // solver return
  EXPECT_NE(md.find("| sift | 20 | 10.0 | 1.0 | 40.0 | 10.0 | 3.0 | 64.0 | 1 |"), std::string::npos) << md;
  for (const char* png : {"recall.png", "latency.png", "error_cdf.png"}) {
    const cv::Mat img = cv::imread(dir + "/" + png);
    ASSERT_FALSE(img.empty()) << png;
    EXPECT_GT(img.cols, 900);
    // Something besides the white background was drawn.
    cv::Mat grey;
    cv::cvtColor(img, grey, cv::COLOR_BGR2GRAY);
    EXPECT_GT(cv::countNonZero(grey < 200), 2000) << png;
  }
}

}  // namespace
}  // namespace rim::eval
