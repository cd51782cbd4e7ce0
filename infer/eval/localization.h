// Localization metrics as the paper reports them (Section 4.1 "pose evaluation", Tables 5-7 and the
// supplementary stress tests):
//   - Recall@K at radius r for the retrieval order and for the re-ranked order (a query is found
//     when one of its first K candidates lies within r metres), in 3D and XY (ENU at the area
//     origin), keys as recall.h's RecallKey;
//   - PnP solver-return rate (finite pose returned) over all queries;
//   - median 3D / XY translation and rotation errors over the finite returns only (conditional
//     diagnostics, finite but wrong poses included);
//   - joint t/R recall (5 m/5 deg and 3 m/3 deg, 3D translation error) over ALL queries, failures
//     counting as misses;
//   - per-stage latency medians over queries run one at a time after warm-up, per K.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>

#include <map>
#include <nlohmann/json_fwd.hpp>
#include <string>
#include <vector>

#include "infer/eval/recall.h"

namespace rim::eval {

// One query as the metrics see it; positions in the area's ENU frame (metres).
struct PoseRecord {
  std::string id;
  Eigen::Vector3d truth_enu = Eigen::Vector3d::Zero();
  Eigen::Quaterniond truth_rotation = Eigen::Quaterniond::Identity();  // ecef_from_cam rotation
  std::vector<Eigen::Vector3d> retrieved_enu;  // candidate camera centres, retrieval order
  std::vector<Eigen::Vector3d> reranked_enu;   // the same, re-ranked order
  bool ok = false;                             // PnP returned a finite pose
  Eigen::Vector3d estimate_enu = Eigen::Vector3d::Zero();
  Eigen::Quaterniond estimate_rotation = Eigen::Quaterniond::Identity();
};

struct LocalizationMetrics {
  int queries = 0;
  int finite = 0;                 // PnP returns
  RecallTable retrieval;          // R@K/r/{3d,xy} of the retrieval order
  RecallTable reranked;           // ... after re-ranking
  double solver_return = 0;       // finite / queries
  double median_3d_m = NAN, median_xy_m = NAN, median_rotation_deg = NAN;  // over finite returns
  std::map<std::string, double> joint;  // "5m/5deg", "3m/3deg" over all queries
  std::vector<double> errors_3d_m, errors_xy_m, errors_rotation_deg;  // finite returns (CDFs)
  nlohmann::json ToJson() const;
};

// Candidates lists may be shorter than a K of the options (then they count what they hold).
LocalizationMetrics ComputeLocalizationMetrics(const std::vector<PoseRecord>& records,
                                               const RecallOptions& options = {});

// Recall@K of ranked candidate positions (any length) against the true positions.
RecallTable RecallFromPositions(const std::vector<std::vector<Eigen::Vector3d>>& ranked_enu,
                                const std::vector<Eigen::Vector3d>& truth_enu, const RecallOptions& options);

// Stage latencies of one query (milliseconds).
struct StageLatency {
  double encode = 0, retrieval = 0, matching = 0, verification = 0, pnp = 0;
  double total() const { return encode + retrieval + matching + verification + pnp; }
};
// Medians per stage (and of the per-query totals) for one K.
struct LatencySummary {
  int k = 0;
  int queries = 0;
  StageLatency median;
  double median_total = 0;
};
LatencySummary SummarizeLatency(int k, const std::vector<StageLatency>& per_query);

double Median(std::vector<double> v);  // NaN when empty

struct EvalReport {
  std::string title;                    // e.g. the backend name
  LocalizationMetrics metrics;
  std::vector<LatencySummary> latency;  // one per K
  RecallOptions recall;
};
// Several pipelines side by side (one row each, as the paper compares them).
nlohmann::json ReportJson(const std::vector<EvalReport>& reports);
// Markdown tables laid out like the paper's: re-ranking (Table 5), PnP (Table 6), latency per K
// (Table 7 / the K-scaling table).
std::string ReportMarkdown(const std::vector<EvalReport>& reports);
// Writes report.json, report.md, recall.png, latency.png, error_cdf.png into `dir` (plots.h).
void WriteReport(const std::vector<EvalReport>& reports, const std::string& dir);

}  // namespace rim::eval
