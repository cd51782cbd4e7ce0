// Localization metrics as the paper reports them (Section 4.1 "pose evaluation", Tables 5-7 and the
// supplementary stress tests):
//   - Recall@K at radius r for the retrieval order and for the re-ranked order (a query is found
//     when one of its first K candidates lies within r metres), in 3D and XY (ENU at the area
//     origin), keys as recall.h's RecallKey;
//   - PnP solver-return rate (finite pose returned) over all queries;
//   - PnP R@1 at radius r (Table 6): a finite pose within r metres of the truth, XY and 3D, over
//     all queries (failures count as misses);
//   - the Top-1's median XY / 3D distance before and after re-ranking and the mean PnP inliers
//     (Table 4's diagnostic rows);
//   - median 3D / XY translation and rotation errors over the finite returns only (conditional
//     diagnostics, finite but wrong poses included);
//   - joint t/R recall (5 m/5 deg and 3 m/3 deg, 3D translation error) over ALL queries, failures
//     counting as misses;
//   - per-stage latency medians over queries run one at a time after warm-up, per K, and beside
//     them the paper's latency protocol (Section 4.5): the mean over its timed queries of encoding
//     (without the resize), gallery search, matching and USAC-MAGSAC, the final PnP left out.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>

#include <cstdint>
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
  int verified_inliers = 0;  // fundamental inliers of the re-ranked Top-1
  bool pnp_ran = false;      // PnP was called on it
  int pnp_inliers = 0;       // its RANSAC-PnP inliers
};

struct LocalizationMetrics {
  int queries = 0;
  int finite = 0;            // PnP returns
  RecallTable retrieval;     // R@K/r/{3d,xy} of the retrieval order
  RecallTable reranked;      // ... after re-ranking
  double solver_return = 0;  // finite / queries
  double median_3d_m = NAN, median_xy_m = NAN, median_rotation_deg = NAN;  // over finite returns
  std::map<std::string, double> joint;  // "5m/5deg", "3m/3deg" over all queries
  RecallTable pnp_recall;  // "R@1/<r>m/{3d,xy}": finite pose within r, over all queries
  // Median distance of the Top-1 candidate to the truth, retrieval order and re-ranked order.
  double median_top1_xy_m_retrieval = NAN, median_top1_xy_m_reranked = NAN;
  double median_top1_3d_m_retrieval = NAN, median_top1_3d_m_reranked = NAN;
  double mean_verified_inliers = NAN;  // the re-ranked Top-1's fundamental inliers, all queries
  double mean_pnp_inliers = NAN;       // PnP inliers over the queries where PnP ran
  int pnp_ran = 0;                     // queries where PnP ran
  std::vector<double> errors_3d_m, errors_xy_m, errors_rotation_deg;  // finite returns (CDFs)
  // Per query, in the records' order (the bootstrap intervals of the report resample these):
  // the ids, and 1 / 0 for every key of retrieval, reranked and joint.
  std::vector<std::string> ids;
  std::map<std::string, std::vector<uint8_t>> retrieval_hits, reranked_hits, joint_hits;
  nlohmann::json ToJson() const;
};

// Candidates lists may be shorter than a K of the options (then they count what they hold).
LocalizationMetrics ComputeLocalizationMetrics(const std::vector<PoseRecord>& records,
                                               const RecallOptions& options = {});

// Per-query hits (1: one of the first K within r) of ranked candidate positions, keyed as
// RecallTable; RecallFromPositions is their mean.
std::map<std::string, std::vector<uint8_t>> RecallHitsFromPositions(
    const std::vector<std::vector<Eigen::Vector3d>>& ranked_enu,
    const std::vector<Eigen::Vector3d>& truth_enu, const RecallOptions& options);

// Stage latencies of one query (milliseconds).
struct StageLatency {
  double encode = 0, retrieval = 0, matching = 0, verification = 0, pnp = 0;
  double preprocess = 0;  // the part of `encode` spent on resize / normalisation / transfer
  double total() const { return encode + retrieval + matching + verification + pnp; }
  // The paper's protocol (Section 4.5): encoding without the input preparation, gallery search,
  // matching and USAC-MAGSAC; no PnP.
  double paper() const { return encode - preprocess + retrieval + matching + verification; }
};
// One K: medians per stage and of the per-query totals (end to end, ours), and the paper
// protocol's figure, the mean of StageLatency::paper over the same timed queries.
struct LatencySummary {
  int k = 0;
  int queries = 0;  // timed queries
  int warmup = 0;   // untimed queries before them
  StageLatency median;
  double median_total = 0;
  double paper_mean = 0;  // ms, the paper's latency protocol
};
LatencySummary SummarizeLatency(int k, const std::vector<StageLatency>& per_query, int warmup = 0);

double Median(std::vector<double> v);  // NaN when empty

// The evaluation of a per-pose score against the target error (rim eval --calibration): its
// precision-coverage curve (Map-free protocol), the area under it, the precision at 25 % / 50 %
// coverage, the always-accept precision and, for a calibrated probability, the expected
// calibration error (10 equal-mass bins) and the Brier score (NaN for raw scores).
struct ConfidenceScoreRow {
  std::string score;  // "confidence", "pnp_inliers", "pnp_inlier_ratio"
  double auc = NAN, at_25 = NAN, at_50 = NAN, base_rate = NAN, ece = NAN, brier = NAN;
  std::vector<double> coverage, precision;
};
struct ReliabilityPoint {
  int count = 0;
  double mean_probability = 0, fraction_correct = 0;
};
struct ConfidenceSummary {
  double target_m = 5, target_deg = 5;
  int queries = 0;
  std::vector<ConfidenceScoreRow> rows;       // the confidence first, then the baselines
  std::vector<ReliabilityPoint> reliability;  // of the confidence
  bool present() const { return !rows.empty(); }
};

struct EvalReport {
  std::string title;             // e.g. the backend name
  int top_k = 0;                 // candidates re-ranked in the accuracy run (0: not given)
  int min_verified_inliers = 0;  // the Top-1 gate of that run (0: none, always solve)
  double verify_px = 0;  // USAC-MAGSAC and RANSAC-PnP thresholds of that run (px; 0: not given)
  double pnp_px = 0;
  double threshold_side = 0;    // > 0: verify_px / pnp_px are pixels at this longer query side
  double match_threshold = -1;  // dual-softmax threshold (< 0: not given / not dual-softmax)
  LocalizationMetrics metrics;
  std::vector<LatencySummary> latency;  // one per K
  RecallOptions recall;
  ConfidenceSummary confidence;  // empty unless the run had a calibration
};

// The report's statistics: 95 % percentile-bootstrap intervals (queries resampled, seeded) of
// every Recall@K and joint figure of each pipeline, the paired interval of re-ranked minus
// retrieval recall per key, and for each pair of pipelines over the same queries the paired
// interval of their difference (joint recall and re-ranked recall).
inline constexpr int kReportResamples = 1000;
nlohmann::json ReportStatistics(const std::vector<EvalReport>& reports);
// Retrieval recall of several models over the same queries, in order (rim eval-retrieval; the
// adaptation study's start, Stage 1 and Stage 2): each model's rates with their intervals and, for
// each consecutive pair, the paired interval of the difference (later - earlier), as
// ReportStatistics computes them (kReportResamples draws of the queries, seed 0, shared by every
// model and pair). Every model needs the same keys and query count.
struct RecallRun {
  std::string label;
  std::map<std::string, std::vector<uint8_t>> hits;  // per key (RecallKey), per query
};
nlohmann::json RecallComparison(const std::vector<RecallRun>& runs);
// Its tables: each model's recall (%) with the interval, then each consecutive difference (points).
std::string RecallComparisonMarkdown(const nlohmann::json& comparison);

// Several pipelines side by side (one row each, as the paper compares them), with
// ReportStatistics under "statistics".
nlohmann::json ReportJson(const std::vector<EvalReport>& reports);
// Markdown tables laid out like the paper's: re-ranking (Table 5), PnP (Table 6), latency per K
// (Table 7 / the K-scaling table).
std::string ReportMarkdown(const std::vector<EvalReport>& reports);
// Writes report.json, report.md and the figures of plots.h (recall.png, latency.png,
// error_cdf.png, drawn by gnuplot) into `dir`. Without gnuplot the PNGs are skipped with a
// warning (their data and scripts are still written); the reports are written either way.
void WriteReport(const std::vector<EvalReport>& reports, const std::string& dir);

}  // namespace rim::eval
