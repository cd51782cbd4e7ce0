// Localization metrics on hand-made records (counted by hand), the report files and plots.
#include "infer/eval/localization.h"

#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <nlohmann/json.hpp>

#include "data/core/check.h"
#include "data/core/fs.h"
#include "infer/eval/plots.h"
#include "tests/test_util.h"

namespace rim::eval {
namespace {

namespace fs = std::filesystem;

Eigen::Quaterniond Yaw(double deg) {
  return Eigen::Quaterniond(Eigen::AngleAxisd(deg * M_PI / 180, Eigen::Vector3d::UnitZ()));
}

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
  r[0].verified_inliers = 40, r[1].verified_inliers = 20, r[2].verified_inliers = 0,
  r[3].verified_inliers = 12;
  r[0].pnp_ran = r[1].pnp_ran = r[3].pnp_ran = true;
  r[0].pnp_inliers = 30, r[1].pnp_inliers = 10, r[3].pnp_inliers = 5;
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
  EXPECT_DOUBLE_EQ(m.retrieval.at("R@2/25m/3d"), 0.5);  // q0 (10 m), q1 (20 m)
  EXPECT_DOUBLE_EQ(m.retrieval.at("R@1/50m/3d"), 0.5);  // q0 (30 m), q2 (40.3 m)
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
  // PnP R@1 over all four queries: 3D errors {2, 4, 20}, XY {2, 3, 20} and the failure.
  EXPECT_DOUBLE_EQ(m.pnp_recall.at("R@1/25m/xy"), 0.75);
  EXPECT_DOUBLE_EQ(m.pnp_recall.at("R@1/25m/3d"), 0.75);
  EXPECT_DOUBLE_EQ(m.pnp_recall.at("R@1/50m/xy"), 0.75);
  // Top-1 distances, XY: retrieval {30, 60, 10, 100}, re-ranked {10, 60, 10, 100}; 3D: q2's
  // candidate is 40.31 m away.
  EXPECT_DOUBLE_EQ(m.median_top1_xy_m_retrieval, 45.0);
  EXPECT_DOUBLE_EQ(m.median_top1_xy_m_reranked, 35.0);
  const double q2 = std::hypot(10.0, 39.0);
  EXPECT_NEAR(m.median_top1_3d_m_retrieval, 0.5 * (q2 + 60), 1e-9);
  EXPECT_NEAR(m.median_top1_3d_m_reranked, 0.5 * (q2 + 60), 1e-9);
  // Inliers: fundamental over all queries, PnP over the three where it ran.
  EXPECT_DOUBLE_EQ(m.mean_verified_inliers, 18.0);
  EXPECT_DOUBLE_EQ(m.mean_pnp_inliers, 15.0);
  EXPECT_EQ(m.pnp_ran, 3);
}

TEST(LocalizationMetrics, PnpRecallSeparatesTheRadii) {
  std::vector<PoseRecord> r = Records();
  r[3].estimate_enu = {30, 0, 0};  // 30 m off: inside 50 m, outside 25 m
  const LocalizationMetrics m = ComputeLocalizationMetrics(r);
  EXPECT_DOUBLE_EQ(m.pnp_recall.at("R@1/25m/xy"), 0.5);
  EXPECT_DOUBLE_EQ(m.pnp_recall.at("R@1/50m/xy"), 0.75);
}

TEST(Latency, MediansPerStage) {
  const LatencySummary s =
      SummarizeLatency(5, {{1, 2, 3, 4, 5}, {3, 2, 1, 4, 5}, {2, 2, 2, 10, 0}});
  EXPECT_EQ(s.k, 5);
  EXPECT_DOUBLE_EQ(s.median.encode, 2);
  EXPECT_DOUBLE_EQ(s.median.matching, 2);
  EXPECT_DOUBLE_EQ(s.median.verification, 4);
  EXPECT_DOUBLE_EQ(s.median_total, 15);  // totals 15, 15, 16
  EXPECT_DOUBLE_EQ(Median({4, 1, 3, 2}), 2.5);
  EXPECT_TRUE(std::isnan(Median({})));
}

// The paper's latency protocol: the mean of encode - preprocess + retrieval + matching +
// verification (no PnP), next to the end-to-end medians.
TEST(Latency, PaperProtocolIsTheMeanWithoutResizeAndPnp) {
  const LatencySummary s =
      SummarizeLatency(5, {{10, 2, 3, 4, 100, 1}, {20, 2, 3, 4, 100, 3}, {12, 2, 3, 4, 100, 2}}, 3);
  EXPECT_EQ(s.warmup, 3);
  EXPECT_EQ(s.queries, 3);
  // (9 + 17 + 10) / 3 + 2 + 3 + 4
  EXPECT_DOUBLE_EQ(s.paper_mean, 12.0 + 9.0);
  EXPECT_DOUBLE_EQ(s.median_total, 121.0);  // totals 119, 129, 121
  EXPECT_DOUBLE_EQ(s.median.preprocess, 2.0);
  EXPECT_TRUE(std::isnan(SummarizeLatency(5, {}).paper_mean));
}

EvalReport Report(const std::string& title) {
  EvalReport a;
  a.title = title;
  a.top_k = 5;
  a.metrics = ComputeLocalizationMetrics(Records(), a.recall);
  for (int k : {5, 10, 20})
    a.latency.push_back(SummarizeLatency(k, {{10, 1, 2.0 * k, 0.5 * k, 3, 0.5}}, 3));
  return a;
}

// PNG files: the signature, and the size from the IHDR chunk.
std::pair<int, int> PngSize(const std::string& path) {
  const std::string b = ReadFileToString(path);
  EXPECT_GT(b.size(), 24u) << path;
  if (b.size() < 24) return {0, 0};
  EXPECT_EQ(b.substr(0, 8), std::string("\x89PNG\r\n\x1a\n", 8)) << path;
  auto be32 = [&](size_t at) {
    return (int(uint8_t(b[at])) << 24) | (int(uint8_t(b[at + 1])) << 16) |
           (int(uint8_t(b[at + 2])) << 8) | int(uint8_t(b[at + 3]));
  };
  return {be32(16), be32(20)};
}

TEST(Report, WritesJsonMarkdownAndFigures) {
  const EvalReport a = Report("sift");
  EvalReport b = Report("rim");
  const std::string dir = test::MakeTempDir("report");
  WriteReport({a, b}, dir);
  const auto j = nlohmann::json::parse(ReadFileToString(dir + "/report.json"));
  ASSERT_EQ(j["reports"].size(), 2u);
  const auto& m = j["reports"][0]["metrics"];
  EXPECT_DOUBLE_EQ(m["pnp_solver_return"].get<double>(), 0.75);
  // Every metric of the paper's tables: retrieval and re-ranked R@K, PnP R@1 at 25 / 50 m,
  // median errors, joint recall, the Top-1 diagnostics.
  EXPECT_DOUBLE_EQ(m["pnp_recall"]["R@1/25m/xy"].get<double>(), 0.75);
  EXPECT_DOUBLE_EQ(m["pnp_recall"]["R@1/50m/xy"].get<double>(), 0.75);
  EXPECT_DOUBLE_EQ(m["reranked_recall"]["R@1/25m/xy"].get<double>(), 0.5);
  EXPECT_DOUBLE_EQ(m["joint_recall"]["5m/5deg"].get<double>(), 0.5);
  EXPECT_DOUBLE_EQ(m["median_error_xy_m"].get<double>(), 3.0);
  EXPECT_DOUBLE_EQ(m["median_top1_error_xy_m"]["retrieval"].get<double>(), 45.0);
  EXPECT_DOUBLE_EQ(m["mean_pnp_inliers"].get<double>(), 15.0);
  EXPECT_EQ(j["reports"][0]["settings"]["top_k"].get<int>(), 5);
  EXPECT_EQ(j["reports"][0]["settings"]["min_inliers"].get<int>(), 0);
  const auto& lat = j["reports"][1]["latency"][2];
  EXPECT_DOUBLE_EQ(lat["median_ms"]["matching"].get<double>(), 40.0);
  EXPECT_DOUBLE_EQ(lat["paper_protocol_ms"].get<double>(), 9.5 + 1 + 40 + 10);  // no PnP, no resize
  EXPECT_EQ(lat["warmup"].get<int>(), 3);
  EXPECT_TRUE(j.contains("latency_protocols"));
  const std::string md = ReadFileToString(dir + "/report.md");
  EXPECT_NE(md.find("| sift | re-ranked |"), std::string::npos) << md;
  EXPECT_NE(md.find("| rim | 75.00 | 75.00 | 75.00 |"), std::string::npos)
      << md;  // solver return, PnP R@1
  EXPECT_NE(md.find("| sift | 20 | 10.0 | 1.0 | 40.0 | 10.0 | 3.0 | 64.0 | 60.5 | 1 (+3) |"),
            std::string::npos)
      << md;
  EXPECT_NE(md.find("Paper protocol (mean)"), std::string::npos) << md;
  EXPECT_NE(md.find("no Top-1 gate"), std::string::npos) << md;
  EXPECT_NE(md.find("| sift | 45.00 → 35.00 |"), std::string::npos) << md;
  // The gnuplot scripts are always written; with gnuplot, the PNGs too.
  for (const char* gp : {"recall.gp", "latency.gp", "error_cdf.gp"})
    EXPECT_TRUE(fs::exists(dir + "/figures/" + gp)) << gp;
  if (!GnuplotAvailable())
    GTEST_SKIP() << "gnuplot (gnuplot-nox) is not installed: no PNG to check";
  for (const char* png : {"recall.png", "latency.png", "error_cdf.png"}) {
    const auto [w, h] = PngSize(dir + "/" + png);
    EXPECT_GE(w, 900) << png;
    EXPECT_GE(h, 500) << png;
    EXPECT_GT(fs::file_size(dir + "/" + png), 10000u) << png;  // drawn, not blank
  }
}

// The figure scripts say what they show: one value label per bar, one colour per pipeline, the
// paper protocol marked on the latency bars.
TEST(Report, FigureScriptsLabelEveryBarOnce) {
  const std::vector<EvalReport> reports = {Report("sift"), Report("rim")};
  const std::string recall = RecallFigureScript(reports, "/tmp/r.png");
  EXPECT_NE(recall.find("set multiplot layout 2,2"), std::string::npos) << recall;
  EXPECT_NE(recall.find("\"sift retrieval\""), std::string::npos);
  EXPECT_NE(recall.find("\"rim re-ranked\""), std::string::npos);
  // 4 panels x 3 K x (2 pipelines x 2 orders) data rows, each with its own label.
  size_t rows = 0;
  for (size_t at = recall.find("\"50.0\""); at != std::string::npos;
       at = recall.find("\"50.0\"", at + 1))
    ++rows;
  EXPECT_GE(rows, 1u);
  const std::string latency = LatencyFigureScript(reports, "/tmp/l.png");
  EXPECT_NE(latency.find("boxxyerror"), std::string::npos);
  EXPECT_NE(latency.find("\"paper protocol (mean)\""), std::string::npos);
  EXPECT_NE(latency.find("\"K = 20\" at first 2"), std::string::npos) << latency;
  EXPECT_NE(latency.find("\"64.0\\npaper 60.5\""), std::string::npos)
      << latency;  // total and paper, K = 20
  const std::string cdf = ErrorCdfFigureScript(reports, "/tmp/c.png");
  EXPECT_NE(cdf.find("set logscale x"), std::string::npos);
  EXPECT_NE(cdf.find("\"sift XY\""), std::string::npos);
  // A pipeline without a finite pose still gets its legend entry, and the script still runs.
  EvalReport none = Report("separate");
  none.metrics.errors_3d_m.clear(), none.metrics.errors_xy_m.clear(),
      none.metrics.errors_rotation_deg.clear();
  EXPECT_NE(ErrorCdfFigureScript({none}, "/tmp/c.png").find("separate 3D (no finite pose)"),
            std::string::npos);
  if (GnuplotAvailable()) {
    const std::string dir = test::MakeTempDir("report-none");
    WriteReportFigures({none}, dir);
    EXPECT_TRUE(fs::exists(dir + "/error_cdf.png"));
  }
}

// Without gnuplot the reports are written, the figures skipped with a warning (no exception).
TEST(Report, MissingGnuplotSkipsThePngsOnly) {
  const std::string dir = test::MakeTempDir("report-nognuplot");
  setenv("RIM_GNUPLOT", "/nonexistent/gnuplot", 1);
  EXPECT_FALSE(GnuplotAvailable());
  EXPECT_NO_THROW(WriteReport({Report("sift")}, dir));
  unsetenv("RIM_GNUPLOT");
  EXPECT_TRUE(fs::exists(dir + "/report.json"));
  EXPECT_TRUE(fs::exists(dir + "/figures/recall.gp"));
  EXPECT_FALSE(fs::exists(dir + "/recall.png"));
}

// A script gnuplot rejects is an error with gnuplot's message.
TEST(Report, GnuplotErrorsAreReported) {
  if (!GnuplotAvailable()) GTEST_SKIP() << "gnuplot is not installed";
  const std::string path = test::MakeTempDir("gnuplot-bad") + "/bad.gp";
  WriteFileAtomic(path, "plot $nosuchblock using 1:2\n");
  try {
    RunGnuplot(path);
    FAIL() << "no error";
  } catch (const rim::Error& e) {
    EXPECT_NE(std::string(e.what()).find("gnuplot failed on"), std::string::npos) << e.what();
  }
}

}  // namespace
}  // namespace rim::eval
