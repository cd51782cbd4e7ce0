#include "infer/eval/localization.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <sstream>
#include <tuple>

#include "data/core/check.h"
#include "data/core/fs.h"
#include "infer/eval/bootstrap.h"
#include "infer/eval/plots.h"

namespace rim::eval {
namespace {

constexpr double kRadToDeg = 180.0 / M_PI;

double RotationDeg(const Eigen::Quaterniond& a, const Eigen::Quaterniond& b) {
  const Eigen::Quaterniond d = a.conjugate() * b;
  return 2.0 * std::atan2(d.vec().norm(), std::abs(d.w())) * kRadToDeg;
}

std::string Pct(double v) {
  char buf[32];
  std::snprintf(buf, sizeof(buf), "%.2f", 100.0 * v);
  return buf;
}
std::string Num(double v, const char* fmt = "%.2f") {
  if (!std::isfinite(v)) return "–";
  char buf[32];
  std::snprintf(buf, sizeof(buf), fmt, v);
  return buf;
}

nlohmann::json Finite(double v) {
  return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(nullptr);
}

}  // namespace

double Median(std::vector<double> v) {
  if (v.empty()) return NAN;
  const size_t n = v.size();
  std::nth_element(v.begin(), v.begin() + n / 2, v.end());
  const double hi = v[n / 2];
  if (n % 2 == 1) return hi;
  return 0.5 * (hi + *std::max_element(v.begin(), v.begin() + n / 2));
}

std::map<std::string, std::vector<uint8_t>> RecallHitsFromPositions(
    const std::vector<std::vector<Eigen::Vector3d>>& ranked_enu,
    const std::vector<Eigen::Vector3d>& truth_enu, const RecallOptions& options) {
  RIM_CHECK_EQ(ranked_enu.size(), truth_enu.size())
      << "recall: " << ranked_enu.size() << " rankings for " << truth_enu.size() << " queries";
  std::map<std::string, std::vector<uint8_t>> hits;
  for (bool xy : {false, true}) {
    for (double radius : options.radii_m) {
      for (int k : options.ks) {
        std::vector<uint8_t>& h = hits[RecallKey(k, radius, xy)];
        h.assign(truth_enu.size(), 0);
        for (size_t q = 0; q < truth_enu.size(); ++q) {
          const size_t n = std::min<size_t>(k, ranked_enu[q].size());
          for (size_t i = 0; i < n; ++i) {
            Eigen::Vector3d d = ranked_enu[q][i] - truth_enu[q];
            if (xy) d.z() = 0;
            if (d.norm() <= radius) {
              h[q] = 1;
              break;
            }
          }
        }
      }
    }
  }
  return hits;
}

namespace {
RecallTable MeanOfHits(const std::map<std::string, std::vector<uint8_t>>& hits) {
  RecallTable table;
  for (const auto& [key, h] : hits) {
    double found = 0;
    for (uint8_t x : h) found += x;
    table[key] = h.empty() ? 0.0 : found / static_cast<double>(h.size());
  }
  return table;
}

}  // namespace

LocalizationMetrics ComputeLocalizationMetrics(const std::vector<PoseRecord>& records,
                                               const RecallOptions& options) {
  LocalizationMetrics m;
  m.queries = static_cast<int>(records.size());
  std::vector<std::vector<Eigen::Vector3d>> retrieved, reranked;
  std::vector<Eigen::Vector3d> truth;
  int joint5 = 0, joint3 = 0;
  std::vector<uint8_t>& hit5 = m.joint_hits["5m/5deg"];
  std::vector<uint8_t>& hit3 = m.joint_hits["3m/3deg"];
  for (const auto& r : records) {
    retrieved.push_back(r.retrieved_enu);
    reranked.push_back(r.reranked_enu);
    truth.push_back(r.truth_enu);
    m.ids.push_back(r.id);
    hit5.push_back(0);
    hit3.push_back(0);
    if (!r.ok) continue;
    ++m.finite;
    const Eigen::Vector3d d = r.estimate_enu - r.truth_enu;
    const double e3 = d.norm(), exy = d.head<2>().norm(),
                 er = RotationDeg(r.estimate_rotation, r.truth_rotation);
    m.errors_3d_m.push_back(e3);
    m.errors_xy_m.push_back(exy);
    m.errors_rotation_deg.push_back(er);
    hit5.back() = e3 <= 5.0 && er <= 5.0;
    hit3.back() = e3 <= 3.0 && er <= 3.0;
    joint5 += hit5.back();
    joint3 += hit3.back();
  }
  m.retrieval_hits = RecallHitsFromPositions(retrieved, truth, options);
  m.reranked_hits = RecallHitsFromPositions(reranked, truth, options);
  m.retrieval = MeanOfHits(m.retrieval_hits);
  m.reranked = MeanOfHits(m.reranked_hits);
  const double n = std::max(1, m.queries);
  m.solver_return = m.queries ? m.finite / n : 0.0;
  m.median_3d_m = Median(m.errors_3d_m);
  m.median_xy_m = Median(m.errors_xy_m);
  m.median_rotation_deg = Median(m.errors_rotation_deg);
  m.joint["5m/5deg"] = m.queries ? joint5 / n : 0.0;
  m.joint["3m/3deg"] = m.queries ? joint3 / n : 0.0;
  // PnP R@1: the estimate within r of the truth (the finite returns' errors), over all queries.
  for (bool xy : {false, true}) {
    const std::vector<double>& e = xy ? m.errors_xy_m : m.errors_3d_m;
    for (double radius : options.radii_m) {
      const auto found = std::count_if(e.begin(), e.end(), [&](double x) { return x <= radius; });
      m.pnp_recall[RecallKey(1, radius, xy)] = m.queries ? found / n : 0.0;
    }
  }
  // The Top-1's distance to the truth before and after re-ranking (queries with candidates).
  std::vector<double> xy_ret, xy_rr, d3_ret, d3_rr;
  double verified = 0, pnp_inliers = 0;
  for (const auto& r : records) {
    verified += r.verified_inliers;
    if (r.pnp_ran) {
      ++m.pnp_ran;
      pnp_inliers += r.pnp_inliers;
    }
    if (!r.retrieved_enu.empty()) {
      const Eigen::Vector3d d = r.retrieved_enu.front() - r.truth_enu;
      d3_ret.push_back(d.norm());
      xy_ret.push_back(d.head<2>().norm());
    }
    if (!r.reranked_enu.empty()) {
      const Eigen::Vector3d d = r.reranked_enu.front() - r.truth_enu;
      d3_rr.push_back(d.norm());
      xy_rr.push_back(d.head<2>().norm());
    }
  }
  m.median_top1_xy_m_retrieval = Median(xy_ret);
  m.median_top1_xy_m_reranked = Median(xy_rr);
  m.median_top1_3d_m_retrieval = Median(d3_ret);
  m.median_top1_3d_m_reranked = Median(d3_rr);
  if (m.queries) m.mean_verified_inliers = verified / m.queries;
  if (m.pnp_ran) m.mean_pnp_inliers = pnp_inliers / m.pnp_ran;
  return m;
}

nlohmann::json LocalizationMetrics::ToJson() const {
  return {{"queries", queries},
          {"pnp_solver_return", solver_return},
          {"pnp_finite", finite},
          {"retrieval_recall", retrieval},
          {"reranked_recall", reranked},
          {"median_error_3d_m", Finite(median_3d_m)},
          {"median_error_xy_m", Finite(median_xy_m)},
          {"median_error_rotation_deg", Finite(median_rotation_deg)},
          {"joint_recall", joint},
          {"pnp_recall", pnp_recall},
          {"median_top1_error_xy_m",
           {{"retrieval", Finite(median_top1_xy_m_retrieval)},
            {"reranked", Finite(median_top1_xy_m_reranked)}}},
          {"median_top1_error_3d_m",
           {{"retrieval", Finite(median_top1_3d_m_retrieval)},
            {"reranked", Finite(median_top1_3d_m_reranked)}}},
          {"mean_verified_inliers", Finite(mean_verified_inliers)},
          {"mean_pnp_inliers", Finite(mean_pnp_inliers)},
          {"pnp_ran", pnp_ran}};
}

LatencySummary SummarizeLatency(int k, const std::vector<StageLatency>& q, int warmup) {
  LatencySummary s;
  s.k = k;
  s.queries = static_cast<int>(q.size());
  s.warmup = warmup;
  double paper = 0;
  for (const auto& x : q) paper += x.paper();
  s.paper_mean = q.empty() ? NAN : paper / q.size();
  auto med = [&](auto f) {
    std::vector<double> v;
    for (const auto& x : q) v.push_back(f(x));
    return Median(v);
  };
  s.median.encode = med([](const StageLatency& x) { return x.encode; });
  s.median.retrieval = med([](const StageLatency& x) { return x.retrieval; });
  s.median.matching = med([](const StageLatency& x) { return x.matching; });
  s.median.verification = med([](const StageLatency& x) { return x.verification; });
  s.median.pnp = med([](const StageLatency& x) { return x.pnp; });
  s.median.preprocess = med([](const StageLatency& x) { return x.preprocess; });
  s.median_total = med([](const StageLatency& x) { return x.total(); });
  return s;
}

namespace {

nlohmann::json IntervalJson(const Interval& i) {
  return {{"value", Finite(i.value)}, {"lo", Finite(i.lo)}, {"hi", Finite(i.hi)}};
}

nlohmann::json RateIntervals(const std::map<std::string, std::vector<uint8_t>>& hits,
                             const std::vector<std::vector<uint32_t>>& draws, double level) {
  nlohmann::json out = nlohmann::json::object();
  for (const auto& [key, h] : hits) out[key] = IntervalJson(BootstrapRate(h, draws, level));
  return out;
}

// Paired differences b - a for every key the two share.
nlohmann::json DifferenceIntervals(const std::map<std::string, std::vector<uint8_t>>& a,
                                   const std::map<std::string, std::vector<uint8_t>>& b,
                                   const std::vector<std::vector<uint32_t>>& draws, double level) {
  nlohmann::json out = nlohmann::json::object();
  for (const auto& [key, ha] : a) {
    auto it = b.find(key);
    if (it == b.end() || it->second.size() != ha.size()) continue;
    out[key] = IntervalJson(PairedBootstrapDifference(ha, it->second, draws, level));
  }
  return out;
}

}  // namespace

nlohmann::json ReportStatistics(const std::vector<EvalReport>& reports) {
  BootstrapOptions bo;
  bo.resamples = kReportResamples;
  // One set of draws per query count (the pipelines of a report share theirs).
  std::map<size_t, std::vector<std::vector<uint32_t>>> draws_of;
  auto draws_for = [&](size_t n) -> const std::vector<std::vector<uint32_t>>& {
    auto it = draws_of.find(n);
    if (it == draws_of.end()) it = draws_of.emplace(n, BootstrapDraws(n, bo)).first;
    return it->second;
  };
  nlohmann::json pipelines = nlohmann::json::object(), comparisons = nlohmann::json::array();
  for (const auto& r : reports) {
    const auto& m = r.metrics;
    const auto& draws = draws_for(m.ids.size());
    pipelines[r.title] = {{"retrieval_recall", RateIntervals(m.retrieval_hits, draws, bo.level)},
                          {"reranked_recall", RateIntervals(m.reranked_hits, draws, bo.level)},
                          {"joint_recall", RateIntervals(m.joint_hits, draws, bo.level)},
                          {"reranking_gain", DifferenceIntervals(m.retrieval_hits, m.reranked_hits,
                                                                 draws, bo.level)}};
  }
  for (size_t i = 0; i < reports.size(); ++i) {
    for (size_t j = i + 1; j < reports.size(); ++j) {
      const auto& a = reports[i].metrics;
      const auto& b = reports[j].metrics;
      if (a.ids != b.ids || a.ids.empty()) continue;  // paired only over the same queries
      const auto& draws = draws_for(a.ids.size());
      comparisons.push_back(
          {{"a", reports[i].title},
           {"b", reports[j].title},
           {"joint_recall", DifferenceIntervals(a.joint_hits, b.joint_hits, draws, bo.level)},
           {"reranked_recall",
            DifferenceIntervals(a.reranked_hits, b.reranked_hits, draws, bo.level)}});
    }
  }
  return {{"method",
           "percentile bootstrap over the queries (paired for differences: b - a, re-ranked - "
           "retrieval), seeded"},
          {"resamples", bo.resamples},
          {"level", bo.level},
          {"seed", bo.seed},
          {"pipelines", pipelines},
          {"comparisons", comparisons}};
}

nlohmann::json RecallComparison(const std::vector<RecallRun>& runs) {
  RIM_CHECK(!runs.empty()) << "recall comparison: no models";
  const auto& keys = runs.front().hits;
  RIM_CHECK(!keys.empty()) << "recall comparison: " << runs.front().label << " has no recall";
  const size_t n = keys.begin()->second.size();
  RIM_CHECK(n > 0) << "recall comparison: no queries";
  for (const auto& r : runs) {
    RIM_CHECK_EQ(r.hits.size(), keys.size())
        << "recall comparison: " << r.label << " has other recall keys than " << runs.front().label;
    for (const auto& [key, h] : r.hits) {
      RIM_CHECK(keys.count(key)) << "recall comparison: " << r.label << " has the key " << key
                                 << ", " << runs.front().label << " does not";
      RIM_CHECK_EQ(h.size(), n) << "recall comparison: " << r.label << " " << key
                                << ": queries (paired differences need the same queries)";
    }
  }
  BootstrapOptions bo;
  bo.resamples = kReportResamples;
  const auto draws = BootstrapDraws(n, bo);
  nlohmann::json models = nlohmann::json::array(), differences = nlohmann::json::array();
  for (const auto& r : runs)
    models.push_back({{"label", r.label}, {"recall", RateIntervals(r.hits, draws, bo.level)}});
  for (size_t i = 0; i + 1 < runs.size(); ++i)
    differences.push_back(
        {{"a", runs[i].label},
         {"b", runs[i + 1].label},
         {"recall", DifferenceIntervals(runs[i].hits, runs[i + 1].hits, draws, bo.level)}});
  return {{"method",
           "percentile bootstrap over the queries, paired for the differences (b - a), seeded"},
          {"queries", n},
          {"resamples", bo.resamples},
          {"level", bo.level},
          {"seed", bo.seed},
          {"models", models},
          {"differences", differences}};
}

std::string RecallComparisonMarkdown(const nlohmann::json& c) {
  const nlohmann::json& models = c.at("models");
  RIM_CHECK(!models.empty()) << "recall comparison: no models";
  std::vector<std::string> keys;
  for (const auto& [key, v] : models.front().at("recall").items()) keys.push_back(key);
  // As the report's tables: XY before 3D, then by radius, then by K ("R@<k>/<r>m/<xy|3d>").
  auto order = [](const std::string& key) {
    int k = 0;
    double r = 0;
    char d[8] = {0};
    std::sscanf(key.c_str(), "R@%d/%lfm/%7s", &k, &r, d);
    return std::make_tuple(std::string(d) == "xy" ? 0 : 1, r, k, key);
  };
  std::sort(keys.begin(), keys.end(),
            [&](const std::string& a, const std::string& b) { return order(a) < order(b); });
  auto cell = [](const nlohmann::json& i, const char* sign) {
    if (i.at("value").is_null()) return std::string("–");
    return Num(100 * i.at("value").get<double>(), sign) + " [" +
           Num(100 * i.at("lo").get<double>(), sign) + ", " +
           Num(100 * i.at("hi").get<double>(), sign) + "]";
  };
  std::ostringstream md;
  md << "## Recall@K (%), 95 % bootstrap intervals (" << c.at("queries").get<size_t>()
     << " queries)\n\n| model |";
  for (const auto& k : keys) md << " " << k << " |";
  md << "\n|---|";
  for (size_t i = 0; i < keys.size(); ++i) md << "---:|";
  md << "\n";
  for (const auto& m : models) {
    md << "| " << m.at("label").get<std::string>() << " |";
    for (const auto& k : keys) md << " " << cell(m.at("recall").at(k), "%.1f") << " |";
    md << "\n";
  }
  if (!c.at("differences").empty()) {
    md << "\n## Paired differences (points), 95 % bootstrap intervals\n\n| difference |";
    for (const auto& k : keys) md << " " << k << " |";
    md << "\n|---|";
    for (size_t i = 0; i < keys.size(); ++i) md << "---:|";
    md << "\n";
    for (const auto& d : c.at("differences")) {
      md << "| " << d.at("b").get<std::string>() << " − " << d.at("a").get<std::string>() << " |";
      for (const auto& k : keys) md << " " << cell(d.at("recall").at(k), "%+.1f") << " |";
      md << "\n";
    }
  }
  return md.str();
}

nlohmann::json ReportJson(const std::vector<EvalReport>& reports) {
  nlohmann::json all = nlohmann::json::array();
  for (const auto& r : reports) {
    nlohmann::json lat = nlohmann::json::array();
    for (const auto& l : r.latency)
      lat.push_back({{"k", l.k},
                     {"queries", l.queries},
                     {"warmup", l.warmup},
                     {"median_ms",
                      {{"encode", l.median.encode},
                       {"retrieval", l.median.retrieval},
                       {"matching", l.median.matching},
                       {"verification", l.median.verification},
                       {"pnp", l.median.pnp},
                       {"preprocess", l.median.preprocess},
                       {"total", l.median_total}}},
                     {"paper_protocol_ms", Finite(l.paper_mean)}});
    nlohmann::json settings = {{"min_inliers", r.min_verified_inliers}};
    if (r.top_k > 0) settings["top_k"] = r.top_k;
    if (r.verify_px > 0) settings["verify_px"] = r.verify_px;
    if (r.pnp_px > 0) settings["pnp_px"] = r.pnp_px;
    if (r.threshold_side > 0) settings["threshold_side"] = r.threshold_side;
    if (r.match_threshold >= 0) settings["match_threshold"] = r.match_threshold;
    nlohmann::json entry = {{"pipeline", r.title},
                            {"settings", settings},
                            {"metrics", r.metrics.ToJson()},
                            {"latency", lat}};
    if (r.confidence.present()) {
      nlohmann::json rows = nlohmann::json::array(), bins = nlohmann::json::array();
      for (const auto& row : r.confidence.rows)
        rows.push_back({{"score", row.score},
                        {"auc", Finite(row.auc)},
                        {"precision_at_25", Finite(row.at_25)},
                        {"precision_at_50", Finite(row.at_50)},
                        {"always_accept_precision", Finite(row.base_rate)},
                        {"ece", Finite(row.ece)},
                        {"brier", Finite(row.brier)},
                        {"coverage", row.coverage},
                        {"precision", row.precision}});
      for (const auto& b : r.confidence.reliability)
        bins.push_back({{"count", b.count},
                        {"mean_probability", b.mean_probability},
                        {"fraction_correct", b.fraction_correct}});
      entry["confidence"] = {{"target_m", r.confidence.target_m},
                             {"target_deg", r.confidence.target_deg},
                             {"queries", r.confidence.queries},
                             {"scores", rows},
                             {"reliability", bins}};
    }
    all.push_back(entry);
  }
  return {{"reports", all},
          {"statistics", ReportStatistics(reports)},
          {"latency_protocols",
           {{"median_ms",
             "end to end per stage, median over the timed queries (resize inside encode, final PnP "
             "included)"},
            {"paper_protocol_ms",
             "the paper's (Section 4.5): mean over the timed queries after the warm-ups of "
             "encoding without the resize, gallery search, matching and USAC-MAGSAC; no I/O, "
             "no final PnP"}}}};
}

std::string ReportMarkdown(const std::vector<EvalReport>& reports) {
  std::ostringstream md;
  RIM_CHECK(!reports.empty()) << "report: no pipelines";
  const RecallOptions& ro = reports.front().recall;
  // Retrieval and re-ranking (Tables 1-5 layout): XY then 3D, per radius, R@K.
  md << "## Recall@K (%) — retrieval and after re-ranking\n\n| Pipeline | Order |";
  for (const char* dist : {"XY", "3D"})
    for (double r : ro.radii_m)
      for (int k : ro.ks) md << " " << dist << " R@" << k << " " << Num(r, "%g") << " m |";
  md << "\n|---|---|";
  for (size_t i = 0; i < 2 * ro.radii_m.size() * ro.ks.size(); ++i) md << "---:|";
  md << "\n";
  for (const auto& rep : reports) {
    for (int reranked = 0; reranked < 2; ++reranked) {
      const RecallTable& t = reranked ? rep.metrics.reranked : rep.metrics.retrieval;
      md << "| " << rep.title << " | " << (reranked ? "re-ranked" : "retrieval") << " |";
      for (bool xy : {true, false})
        for (double r : ro.radii_m)
          for (int k : ro.ks) md << " " << Pct(t.at(RecallKey(k, r, xy))) << " |";
      md << "\n";
    }
  }
  // PnP (Table 6 layout).
  md << "\n## Pose (PnP on the re-ranked Top-1)\n\n"
     << "| Pipeline | Solver return (%) |";
  for (double r : ro.radii_m) md << " PnP R@1 XY " << Num(r, "%g") << " m (%) |";
  md << " Median 3D (m) | Median XY (m) | Median rotation (°) | Joint 5 m/5° (%) | Joint 3 m/3° "
        "(%) | Queries |\n|---|";
  for (size_t i = 0; i < ro.radii_m.size() + 7; ++i) md << "---:|";
  md << "\n";
  for (const auto& rep : reports) {
    const auto& m = rep.metrics;
    md << "| " << rep.title << " | " << Pct(m.solver_return) << " |";
    for (double r : ro.radii_m) md << " " << Pct(m.pnp_recall.at(RecallKey(1, r, true))) << " |";
    md << " " << Num(m.median_3d_m) << " | " << Num(m.median_xy_m) << " | "
       << Num(m.median_rotation_deg) << " | " << Pct(m.joint.at("5m/5deg")) << " | "
       << Pct(m.joint.at("3m/3deg")) << " | " << m.queries << " |\n";
  }
  md << "\nSolver return, PnP R@1 and joint recall are over all queries (failures count as "
        "misses); median errors "
        "are over finite solver returns.";
  {
    const EvalReport& f = reports.front();
    if (f.top_k > 0) md << " Top-K = " << f.top_k << ";";
    md << (f.min_verified_inliers > 0
               ? " Top-1 gate: at least " + std::to_string(f.min_verified_inliers) +
                     " fundamental inliers."
               : std::string(" no Top-1 gate (always solve, as the paper)."));
    if (f.verify_px > 0)
      md << " USAC-MAGSAC at " << Num(f.verify_px, "%g") << " px, RANSAC-PnP at "
         << Num(f.pnp_px, "%g") << " px"
         << (f.threshold_side > 0
                 ? " of the query resized to a longer side of " + Num(f.threshold_side, "%g") +
                       " px (scaled to its size, as the paper's 8 px at 322 px)."
                 : std::string(" of the query image."));
  }
  md << "\n\n## Re-ranking diagnostics (Top-1)\n\n"
     << "| Pipeline | Median Top-1 XY (m), retrieval → re-ranked | Median Top-1 3D (m), retrieval "
        "→ re-ranked | "
        "Mean fundamental inliers | Mean PnP inliers | PnP ran |\n|---|---:|---:|---:|---:|---:|\n";
  for (const auto& rep : reports) {
    const auto& m = rep.metrics;
    md << "| " << rep.title << " | " << Num(m.median_top1_xy_m_retrieval) << " → "
       << Num(m.median_top1_xy_m_reranked) << " | " << Num(m.median_top1_3d_m_retrieval) << " → "
       << Num(m.median_top1_3d_m_reranked) << " | " << Num(m.mean_verified_inliers, "%.1f") << " | "
       << Num(m.mean_pnp_inliers, "%.1f") << " | " << m.pnp_ran << " |\n";
  }
  // Statistics: 95 % bootstrap intervals of the headline figures and paired differences.
  {
    const nlohmann::json st = ReportStatistics(reports);
    // A member or null (the keys depend on the recall options and the pipelines' queries).
    auto sub = [](const nlohmann::json& j, const std::string& key) -> const nlohmann::json& {
      static const nlohmann::json null_json;
      return j.is_object() && j.contains(key) ? j[key] : null_json;
    };
    auto iv = [&](const nlohmann::json& j) {
      if (!sub(j, "value").is_number() || !sub(j, "lo").is_number()) return std::string("–");
      return Pct(j["value"].get<double>()) + " [" + Pct(j["lo"].get<double>()) + ", " +
             Pct(j["hi"].get<double>()) + "]";
    };
    const double r_far = ro.radii_m.empty() ? 0.0 : ro.radii_m.back();
    const std::string far = RecallKey(1, r_far, true);
    md << "\n## Statistics (95 % bootstrap intervals, " << st["resamples"].get<int>()
       << " resamples of the queries, seeded)\n\n"
       << "| Pipeline | Joint 5 m/5° (%) | Joint 3 m/3° (%) | XY R@1 " << Num(r_far, "%g")
       << " m re-ranked (%) | re-ranking gain there (points, paired) "
          "|\n|---|---:|---:|---:|---:|\n";
    for (const auto& rep : reports) {
      const auto& p = sub(st["pipelines"], rep.title);
      md << "| " << rep.title << " | " << iv(sub(sub(p, "joint_recall"), "5m/5deg")) << " | "
         << iv(sub(sub(p, "joint_recall"), "3m/3deg")) << " | "
         << iv(sub(sub(p, "reranked_recall"), far)) << " | "
         << iv(sub(sub(p, "reranking_gain"), far)) << " |\n";
    }
    if (!st["comparisons"].empty()) {
      md << "\nPaired differences b − a over the same queries (points): a difference whose "
            "interval holds 0 is within the sampling noise of this query set.\n\n"
         << "| a | b | Joint 5 m/5° | Joint 3 m/3° | XY R@1 " << Num(r_far, "%g")
         << " m re-ranked |\n|---|---|---:|---:|---:|\n";
      for (const auto& c : st["comparisons"])
        md << "| " << c["a"].get<std::string>() << " | " << c["b"].get<std::string>() << " | "
           << iv(sub(sub(c, "joint_recall"), "5m/5deg")) << " | "
           << iv(sub(sub(c, "joint_recall"), "3m/3deg")) << " | "
           << iv(sub(sub(c, "reranked_recall"), far)) << " |\n";
    }
  }
  // Confidence: precision of the accepted poses as a threshold on each score sweeps.
  bool any_confidence = false;
  for (const auto& rep : reports) any_confidence = any_confidence || rep.confidence.present();
  if (any_confidence) {
    md << "\n## Confidence (precision of the accepted poses, Map-free protocol)\n\n"
       << "Poses sorted by the score, most confident first; precision at a coverage is the "
          "fraction within the calibration's target error among the accepted. ECE: 10 "
          "equal-mass bins.\n\n"
       << "| Pipeline | Score | AUC | Precision @ 25 % | Precision @ 50 % | Always accept | ECE | "
          "Brier |\n|---|---|---:|---:|---:|---:|---:|---:|\n";
    for (const auto& rep : reports) {
      if (!rep.confidence.present()) continue;
      for (const auto& row : rep.confidence.rows)
        md << "| " << rep.title << " | " << row.score << " | " << Num(row.auc, "%.3f") << " | "
           << Num(row.at_25, "%.3f") << " | " << Num(row.at_50, "%.3f") << " | "
           << Num(row.base_rate, "%.3f") << " | " << Num(row.ece, "%.3f") << " | "
           << Num(row.brier, "%.3f") << " |\n";
    }
  }
  // Latency (Table 7 / K-scaling layout).
  bool any_latency = false;
  for (const auto& rep : reports) any_latency = any_latency || !rep.latency.empty();
  if (!any_latency) return md.str();
  md << "\n## Per-query latency (ms, one query at a time after warm-up)\n\n"
     << "Stages and Total: medians, end to end (encode includes the resize, Total the final PnP). "
        "Paper protocol: "
        "the mean over the same queries of encoding without the resize, gallery search, matching "
        "and USAC-MAGSAC "
        "(no I/O, no final PnP), as the paper's Section 4.5 times it.\n\n"
     << "| Pipeline | K | Encode | Retrieval | Matching | Verification (USAC) | PnP | Total | "
        "Paper protocol (mean) | "
        "Queries (+ warm-up) |\n"
     << "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n";
  for (const auto& rep : reports)
    for (const auto& l : rep.latency)
      md << "| " << rep.title << " | " << l.k << " | " << Num(l.median.encode, "%.1f") << " | "
         << Num(l.median.retrieval, "%.1f") << " | " << Num(l.median.matching, "%.1f") << " | "
         << Num(l.median.verification, "%.1f") << " | " << Num(l.median.pnp, "%.1f") << " | "
         << Num(l.median_total, "%.1f") << " | " << Num(l.paper_mean, "%.1f") << " | " << l.queries
         << " (+" << l.warmup << ") |\n";
  return md.str();
}

void WriteReport(const std::vector<EvalReport>& reports, const std::string& dir) {
  RIM_CHECK(!reports.empty()) << "report: no pipelines";
  std::filesystem::create_directories(dir);
  WriteFileAtomic(dir + "/report.json", ReportJson(reports).dump(2) + "\n");
  WriteFileAtomic(dir + "/report.md", ReportMarkdown(reports));
  WriteReportFigures(reports, dir);
}

}  // namespace rim::eval
