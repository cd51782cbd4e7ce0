#include "infer/eval/localization.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <sstream>

#include "data/core/check.h"
#include "data/core/fs.h"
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

nlohmann::json Finite(double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(nullptr); }

}  // namespace

double Median(std::vector<double> v) {
  if (v.empty()) return NAN;
  const size_t n = v.size();
  std::nth_element(v.begin(), v.begin() + n / 2, v.end());
  const double hi = v[n / 2];
  if (n % 2 == 1) return hi;
  return 0.5 * (hi + *std::max_element(v.begin(), v.begin() + n / 2));
}

RecallTable RecallFromPositions(const std::vector<std::vector<Eigen::Vector3d>>& ranked_enu,
                                const std::vector<Eigen::Vector3d>& truth_enu, const RecallOptions& options) {
  RIM_CHECK(ranked_enu.size() == truth_enu.size())
      << "recall: " << ranked_enu.size() << " rankings for " << truth_enu.size() << " queries";
  RecallTable table;
  const double nq = static_cast<double>(truth_enu.size());
  for (bool xy : {false, true}) {
    for (double radius : options.radii_m) {
      for (int k : options.ks) {
        int found = 0;
        for (size_t q = 0; q < truth_enu.size(); ++q) {
          const size_t n = std::min<size_t>(k, ranked_enu[q].size());
          for (size_t i = 0; i < n; ++i) {
            Eigen::Vector3d d = ranked_enu[q][i] - truth_enu[q];
            if (xy) d.z() = 0;
            if (d.norm() <= radius) {
              ++found;
              break;
            }
          }
        }
        table[RecallKey(k, radius, xy)] = nq > 0 ? found / nq : 0.0;
      }
    }
  }
  return table;
}

LocalizationMetrics ComputeLocalizationMetrics(const std::vector<PoseRecord>& records, const RecallOptions& options) {
  LocalizationMetrics m;
  m.queries = static_cast<int>(records.size());
  std::vector<std::vector<Eigen::Vector3d>> retrieved, reranked;
  std::vector<Eigen::Vector3d> truth;
  int joint5 = 0, joint3 = 0;
  for (const auto& r : records) {
    retrieved.push_back(r.retrieved_enu);
    reranked.push_back(r.reranked_enu);
    truth.push_back(r.truth_enu);
    if (!r.ok) continue;
    ++m.finite;
    const Eigen::Vector3d d = r.estimate_enu - r.truth_enu;
    const double e3 = d.norm(), exy = d.head<2>().norm(), er = RotationDeg(r.estimate_rotation, r.truth_rotation);
    m.errors_3d_m.push_back(e3);
    m.errors_xy_m.push_back(exy);
    m.errors_rotation_deg.push_back(er);
    joint5 += e3 <= 5.0 && er <= 5.0;
    joint3 += e3 <= 3.0 && er <= 3.0;
  }
  m.retrieval = RecallFromPositions(retrieved, truth, options);
  m.reranked = RecallFromPositions(reranked, truth, options);
  const double n = std::max(1, m.queries);
  m.solver_return = m.queries ? m.finite / n : 0.0;
  m.median_3d_m = Median(m.errors_3d_m);
  m.median_xy_m = Median(m.errors_xy_m);
  m.median_rotation_deg = Median(m.errors_rotation_deg);
  m.joint["5m/5deg"] = m.queries ? joint5 / n : 0.0;
  m.joint["3m/3deg"] = m.queries ? joint3 / n : 0.0;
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
          {"joint_recall", joint}};
}

LatencySummary SummarizeLatency(int k, const std::vector<StageLatency>& q) {
  LatencySummary s;
  s.k = k;
  s.queries = static_cast<int>(q.size());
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
  s.median_total = med([](const StageLatency& x) { return x.total(); });
  return s;
}

nlohmann::json ReportJson(const std::vector<EvalReport>& reports) {
  nlohmann::json all = nlohmann::json::array();
  for (const auto& r : reports) {
    nlohmann::json lat = nlohmann::json::array();
    for (const auto& l : r.latency)
      lat.push_back({{"k", l.k}, {"queries", l.queries},
                     {"median_ms", {{"encode", l.median.encode}, {"retrieval", l.median.retrieval},
                                    {"matching", l.median.matching}, {"verification", l.median.verification},
                                    {"pnp", l.median.pnp}, {"total", l.median_total}}}});
    all.push_back({{"pipeline", r.title}, {"metrics", r.metrics.ToJson()}, {"latency", lat}});
  }
  return {{"reports", all}};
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
  md << " Median 3D (m) | Median XY (m) | Median rotation (°) | Joint 5 m/5° (%) | Joint 3 m/3° (%) | Queries |\n|---|";
  for (size_t i = 0; i < ro.radii_m.size() + 7; ++i) md << "---:|";
  md << "\n";
  for (const auto& rep : reports) {
    const auto& m = rep.metrics;
    md << "| " << rep.title << " | " << Pct(m.solver_return) << " |";
    for (double r : ro.radii_m) {
      int found = 0;
      for (double e : m.errors_xy_m) found += e <= r;
      md << " " << Pct(m.queries ? double(found) / m.queries : 0.0) << " |";
    }
    md << " " << Num(m.median_3d_m) << " | " << Num(m.median_xy_m) << " | " << Num(m.median_rotation_deg) << " | "
       << Pct(m.joint.at("5m/5deg")) << " | " << Pct(m.joint.at("3m/3deg")) << " | " << m.queries << " |\n";
  }
  md << "\nSolver return and joint recall are over all queries (failures count as misses); median errors are "
        "over finite solver returns.\n";
  // Latency (Table 7 / K-scaling layout).
  md << "\n## Per-query latency (ms, median, one query at a time after warm-up)\n\n"
     << "| Pipeline | K | Encode | Retrieval | Matching | Verification (USAC) | PnP | Total | Queries |\n"
     << "|---|---:|---:|---:|---:|---:|---:|---:|---:|\n";
  for (const auto& rep : reports)
    for (const auto& l : rep.latency)
      md << "| " << rep.title << " | " << l.k << " | " << Num(l.median.encode, "%.1f") << " | "
         << Num(l.median.retrieval, "%.1f") << " | " << Num(l.median.matching, "%.1f") << " | "
         << Num(l.median.verification, "%.1f") << " | " << Num(l.median.pnp, "%.1f") << " | "
         << Num(l.median_total, "%.1f") << " | " << l.queries << " |\n";
  return md.str();
}

void WriteReport(const std::vector<EvalReport>& reports, const std::string& dir) {
  RIM_CHECK(!reports.empty()) << "report: no pipelines";
  std::filesystem::create_directories(dir);
  WriteFileAtomic(dir + "/report.json", ReportJson(reports).dump(2) + "\n");
  WriteFileAtomic(dir + "/report.md", ReportMarkdown(reports));
  const RecallOptions& ro = reports.front().recall;
  // Recall bars: R@1 per radius and distance, retrieval vs re-ranked for each pipeline.
  std::vector<std::string> cats;
  for (bool xy : {true, false})
    for (double r : ro.radii_m)
      for (int k : ro.ks) cats.push_back(std::string(xy ? "XY" : "3D") + "@" + std::to_string(k) + " " + Num(r, "%g") + "m");
  std::vector<Series> bars;
  for (const auto& rep : reports) {
    for (int reranked = 0; reranked < 2; ++reranked) {
      Series s;
      s.label = rep.title + (reranked ? " re-ranked" : " retrieval");
      for (bool xy : {true, false})
        for (double r : ro.radii_m)
          for (int k : ro.ks)
            s.y.push_back(100.0 * (reranked ? rep.metrics.reranked : rep.metrics.retrieval).at(RecallKey(k, r, xy)));
      bars.push_back(s);
    }
  }
  ChartOptions bo;
  bo.title = "Recall@K: retrieval vs re-ranking";
  bo.x_label = "distance (XY or 3D) @ K, radius";
  bo.y_label = "recall (%)";
  bo.width = 1400;
  bo.y_max = 105;
  DrawBarChart(dir + "/recall.png", cats, bars, bo);
  // Latency vs K: total per pipeline, and the stages of each.
  std::vector<Series> lines;
  for (const auto& rep : reports) {
    if (rep.latency.empty()) continue;
    const char* names[] = {"total", "encode", "retrieval", "matching", "verification", "pnp"};
    for (int stage = 0; stage < 6; ++stage) {
      Series s;
      s.label = rep.title + " " + names[stage];
      for (const auto& l : rep.latency) {
        const double v[] = {l.median_total, l.median.encode, l.median.retrieval, l.median.matching,
                            l.median.verification, l.median.pnp};
        s.x.push_back(l.k);
        s.y.push_back(v[stage]);
      }
      lines.push_back(s);
    }
  }
  if (!lines.empty()) {
    ChartOptions lo;
    lo.title = "Per-query latency vs K (median)";
    lo.x_label = "K (candidates re-ranked)";
    lo.y_label = "milliseconds";
    lo.width = 1100;
    DrawLineChart(dir + "/latency.png", lines, lo);
  }
  // Error CDFs over all queries (failures never reach 100 %).
  std::vector<Series> cdf_t, cdf_r;
  for (const auto& rep : reports) {
    const auto& m = rep.metrics;
    auto cdf = [&](std::vector<double> e, const std::string& label) {
      std::sort(e.begin(), e.end());
      Series s;
      s.label = label;
      for (size_t i = 0; i < e.size(); ++i) {
        s.x.push_back(e[i]);
        s.y.push_back(100.0 * (i + 1) / std::max(1, m.queries));
      }
      return s;
    };
    cdf_t.push_back(cdf(m.errors_3d_m, rep.title + " 3D"));
    cdf_t.push_back(cdf(m.errors_xy_m, rep.title + " XY"));
    cdf_r.push_back(cdf(m.errors_rotation_deg, rep.title + " rotation"));
  }
  cdf_t.insert(cdf_t.end(), cdf_r.begin(), cdf_r.end());
  ChartOptions co;
  co.title = "Pose error CDF (over all queries)";
  co.x_label = "translation error (m) / rotation error (deg), axis clipped at 30";
  co.y_label = "queries within error (%)";
  co.y_max = 100;
  co.step = true;
  co.x_max = 30;
  co.width = 1100;
  DrawLineChart(dir + "/error_cdf.png", cdf_t, co);
}

}  // namespace rim::eval
