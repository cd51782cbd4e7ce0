#include "infer/bench/confidence_bench.h"

#include <Eigen/Core>
#include <fmt/format.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <random>
#include <vector>

#include "data/core/check.h"
#include "data/db/database.h"
#include "infer/eval/bootstrap.h"
#include "infer/localize/confidence.h"
#include "infer/localize/localizer.h"

namespace rim::bench {
namespace {

using Clock = std::chrono::steady_clock;

double Us(Clock::time_point a, Clock::time_point b) {
  return std::chrono::duration<double, std::micro>(b - a).count();
}

// A localized query: K re-ranked candidates (inliers decreasing), a pose near the Top-1's view,
// PnP statistics, and `inliers` query points for the bounding box.
struct SyntheticQuery {
  localize::QueryResult result;
  std::vector<Eigen::Vector2d> points;
  int width = 640, height = 480;
};

SyntheticQuery MakeQuery(std::mt19937_64& rng, const std::vector<ViewRow>& views, int k,
                         int inliers, int i) {
  std::uniform_int_distribution<int64_t> view(0, int64_t(views.size()) - 1);
  std::uniform_real_distribution<double> u(0, 1);
  SyntheticQuery q;
  localize::QueryResult& r = q.result;
  r.id = "q" + std::to_string(i);
  r.ok = true;
  for (int c = 0; c < k; ++c) {
    localize::Candidate cand;
    cand.view = view(rng);
    cand.retrieval_rank = c;
    cand.score = float(0.9 - 0.05 * c + 0.02 * u(rng));
    cand.verified = true;
    cand.inliers = int(400 * u(rng) / (c + 1));
    r.retrieved.push_back(cand);
  }
  r.reranked = r.retrieved;
  std::sort(r.reranked.begin(), r.reranked.end(),
            [](const auto& a, const auto& b) { return a.inliers > b.inliers; });
  r.verified_inliers = r.reranked.front().inliers;
  r.pnp_ran = true;
  r.correspondences = 200 + int(800 * u(rng));
  r.pnp_inliers = int(r.correspondences * u(rng));
  r.reprojection_rmse_px = 4 * u(rng);
  r.reprojection_median_px = 3 * u(rng);
  r.ecef_from_cam = views[r.reranked.front().view].ecef_from_cam;
  r.ecef_from_cam.translation += Eigen::Vector3d(40 * u(rng), 40 * u(rng), 10 * u(rng));
  for (int p = 0; p < inliers; ++p) q.points.emplace_back(q.width * u(rng), q.height * u(rng));
  return q;
}

// The localizer's inlier bounding box (infer/localize/localizer.cc), over the query's points.
double BboxFraction(const SyntheticQuery& q) {
  if (q.points.empty()) return 0;
  Eigen::Vector2d lo = q.points.front(), hi = lo;
  for (const auto& p : q.points) {
    lo = lo.cwiseMin(p);
    hi = hi.cwiseMax(p);
  }
  const Eigen::Vector2d size =
      (hi - lo).cwiseMax(0.0).cwiseMin(Eigen::Vector2d(double(q.width), double(q.height)));
  return size.x() * size.y() / (double(q.width) * q.height);
}

}  // namespace

void ConfidenceBenchOptions::Check() const {
  RIM_CHECK(queries >= 1) << "rim bench --confidence: --queries must be >= 1, got " << queries;
  RIM_CHECK(runs >= 1) << "rim bench --confidence: --runs must be >= 1, got " << runs;
  RIM_CHECK(warmup >= 0) << "rim bench --confidence: --warmup must be >= 0, got " << warmup;
  RIM_CHECK(views >= 1) << "rim bench --confidence: --views must be >= 1, got " << views;
  RIM_CHECK(k >= 1) << "rim bench --confidence: K must be >= 1, got " << k;
  RIM_CHECK(inliers >= 1) << "rim bench --confidence: inliers must be >= 1, got " << inliers;
  RIM_CHECK(calibration_queries >= 50)
      << "rim bench --confidence: the calibration needs >= 50 queries, got " << calibration_queries;
}

ConfidenceBenchReport RunConfidenceBench(const ConfidenceBenchOptions& o) {
  o.Check();
  std::mt19937_64 rng(o.seed);
  std::normal_distribution<double> g(0, 1);
  std::vector<ViewRow> views(o.views);
  for (int64_t v = 0; v < o.views; ++v) {
    views[v].index = v;
    views[v].ecef_from_cam.translation =
        Eigen::Vector3d(4.2e6, 1.7e6, 4.5e6) + Eigen::Vector3d(g(rng), g(rng), g(rng)) * 1000.0;
  }
  // The calibration: fitted on synthetic results labelled by a planted model of their features.
  std::vector<localize::ConfidenceFeatures> features;
  std::vector<int> labels;
  std::uniform_real_distribution<double> u(0, 1);
  for (int i = 0; i < o.calibration_queries; ++i) {
    const SyntheticQuery q = MakeQuery(rng, views, o.k, 8, i);
    localize::ConfidenceFeatures f = localize::ExtractConfidenceFeatures(q.result, views);
    const double z = 2 * (f.values[1] - 0.5) + (f.values[2] - 4) - 0.5 * f.values[7];
    labels.push_back(u(rng) < 1 / (1 + std::exp(-z)));
    features.push_back(std::move(f));
  }
  const localize::Calibration calibration =
      localize::FitCalibration(features, labels, localize::CalibrationOptions());

  const int total = o.warmup + o.queries * o.runs;
  std::vector<SyntheticQuery> queries;
  queries.reserve(std::min(total, 20000));
  for (int i = 0; i < std::min(total, 20000); ++i)
    queries.push_back(MakeQuery(rng, views, o.k, o.inliers, i));
  double sink = 0;
  auto one = [&](const SyntheticQuery& q, double* t) {
    const auto t0 = Clock::now();
    const double bbox = BboxFraction(q);
    const auto t1 = Clock::now();
    const localize::ConfidenceFeatures f = localize::ExtractConfidenceFeatures(q.result, views);
    const auto t2 = Clock::now();
    const double p = calibration.Probability(f);
    const auto t3 = Clock::now();
    sink += bbox + p;
    t[0] = Us(t0, t1);
    t[1] = Us(t1, t2);
    t[2] = Us(t2, t3);
  };
  double t[3];
  for (int i = 0; i < o.warmup; ++i) one(queries[i % queries.size()], t);
  std::vector<double> bbox_mean, features_mean, probability_mean, total_mean, all;
  for (int run = 0; run < o.runs; ++run) {
    double s[3] = {0, 0, 0};
    for (int i = 0; i < o.queries; ++i) {
      one(queries[(o.warmup + run * o.queries + i) % queries.size()], t);
      for (int j = 0; j < 3; ++j) s[j] += t[j];
      all.push_back(t[0] + t[1] + t[2]);
    }
    bbox_mean.push_back(s[0] / o.queries);
    features_mean.push_back(s[1] / o.queries);
    probability_mean.push_back(s[2] / o.queries);
    total_mean.push_back((s[0] + s[1] + s[2]) / o.queries);
  }
  RIM_CHECK(std::isfinite(sink)) << "rim bench --confidence: a non-finite confidence";
  ConfidenceBenchReport rep;
  rep.queries = o.queries;
  rep.runs = o.runs;
  rep.warmup = o.warmup;
  rep.views = o.views;
  rep.k = o.k;
  rep.inliers = o.inliers;
  rep.isotonic_breakpoints = int(calibration.isotonic.x.size());
  rep.bbox_us = eval::Quantile(bbox_mean, 0.5);
  rep.features_us = eval::Quantile(features_mean, 0.5);
  rep.probability_us = eval::Quantile(probability_mean, 0.5);
  rep.total_us = eval::Quantile(total_mean, 0.5);
  rep.median_us = eval::Quantile(all, 0.5);
  rep.p99_us = eval::Quantile(all, 0.99);
  rep.p999_us = eval::Quantile(all, 0.999);
  rep.max_us = *std::max_element(all.begin(), all.end());
  return rep;
}

std::string FormatConfidenceBenchReport(const ConfidenceBenchReport& r) {
  std::string out = fmt::format(
      "per-pose confidence, one query at a time: {} runs x {} queries ({} warm-up), {} database "
      "views, K = {}, {} PnP inliers, isotonic map of {} breakpoints\n\n",
      r.runs, r.queries, r.warmup, r.views, r.k, r.inliers, r.isotonic_breakpoints);
  out += "| step | mean per query (us, median over runs) |\n|---|---:|\n";
  out += fmt::format("| PnP inliers' bounding box | {:.3f} |\n", r.bbox_us);
  out += fmt::format("| ExtractConfidenceFeatures | {:.3f} |\n", r.features_us);
  out += fmt::format("| Calibration::Probability | {:.3f} |\n", r.probability_us);
  out += fmt::format("| total | {:.3f} |\n\n", r.total_us);
  out += fmt::format(
      "per-query total: median {:.3f} us, 99th percentile {:.3f} us, 99.9th {:.3f} us, max "
      "{:.1f} us (the target is < 1 ms = 1000 us; a maximum far above the 99.9th percentile is "
      "the thread being preempted)\n",
      r.median_us, r.p99_us, r.p999_us, r.max_us);
  return out;
}

}  // namespace rim::bench
