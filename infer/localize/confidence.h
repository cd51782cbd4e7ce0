// A calibrated confidence for every pose (issue 31): the probability that a pose is within a
// target error (default 5 m / 5 deg, 3D translation error and rotation angle, as rim eval's joint
// recall), computed from what the pipeline already knows about the query.
//
//   1. ConfidenceFeatures: a fixed list of statistics of one QueryResult (PnP inliers and inlier
//      ratio, the re-ranked Top-1's fundamental inliers and its margin to the runner-up, retrieval
//      similarity and gap, reprojection errors, the spatial spread of the PnP inliers, the
//      distance of the PnP position to the Top-1 view's camera centre). A query without a pose
//      has no features and confidence 0.
//   2. An L2-regularised logistic regression on standardised features, fitted by Newton's method
//      (IRLS; deterministic), gives a score; isotonic regression (pool-adjacent-violators) of the
//      labels on that score gives the calibrated probability.
//   3. Calibration holds both and what they were fitted for (backend, model fingerprint, target
//      error, pipeline options), saved as a small JSON file; rim localize --calibration refuses a
//      file fitted for another backend, model or target.
//   4. Metrics of any score vector against the labels: the precision-coverage curve (the Map-free
//      protocol: precision of the accepted poses vs the fraction accepted) with its area and the
//      precision at 25 % and 50 % coverage; for probabilities the expected calibration error
//      (equal-mass bins) and the Brier score.
// No torch in this header (nor in the math); QueryResult is only declared here.
#pragma once

#include <cstdint>
#include <map>
#include <string>
#include <vector>

namespace rim {
struct ViewRow;
}

namespace rim::localize {

struct QueryResult;

// The features, in this order (names as stored in the calibration file).
const std::vector<std::string>& ConfidenceFeatureNames();

struct ConfidenceFeatures {
  bool posed = false;          // the query has a pose (otherwise `values` is empty)
  std::vector<double> values;  // ConfidenceFeatureNames() order
};

// The features of one result. `views` is the reference database's manifest (the candidates'
// `view` rows index it). Throws when a candidate's view is out of range.
ConfidenceFeatures ExtractConfidenceFeatures(const QueryResult& r,
                                             const std::vector<ViewRow>& views);

// Whether a posed result with ground truth is within `max_m` metres (3D) and `max_deg` degrees
// (rotation angle) of it; false without a pose. Throws without ground truth.
bool WithinTarget(const QueryResult& r, double max_m, double max_deg);

// ---- Models ---------------------------------------------------------------------------------

struct LogisticModel {
  std::vector<double> mean, stddev;  // standardisation of each feature (stddev 1 when constant)
  std::vector<double> weights;       // on the standardised features
  double bias = 0;
  double l2 = 1;  // the penalty it was fitted with (on the weights, not the bias)
  int iterations = 0;
  // The linear score (log-odds) of a feature vector.
  double Score(const std::vector<double>& x) const;
  double Probability(const std::vector<double>& x) const;  // sigmoid(Score)
};

// Fits P(y = 1 | x) = sigmoid(bias + w . (x - mean) / stddev) by Newton's method on the
// L2-penalised log-likelihood (l2 / 2 * |w|^2). Labels 0 / 1; rows of one length. Deterministic.
LogisticModel FitLogistic(const std::vector<std::vector<double>>& x, const std::vector<int>& y,
                          double l2 = 1.0);

// Pool-adjacent-violators: the non-decreasing sequence closest to `y` in weighted least squares
// (weights 1 when `w` is empty), in the order given.
std::vector<double> PoolAdjacentViolators(const std::vector<double>& y,
                                          const std::vector<double>& w = {});

// A non-decreasing piecewise-linear map of scores to probabilities: flat between the lowest and
// highest score of each pooled block, linear between blocks, constant beyond the ends.
struct IsotonicModel {
  std::vector<double> x, y;  // breakpoints, x non-decreasing, y non-decreasing, in [0, 1]
  double Predict(double score) const;
};

// Isotonic regression of 0 / 1 labels on scores (equal scores pooled first).
IsotonicModel FitIsotonic(const std::vector<double>& score, const std::vector<int>& label);

// ---- Calibration ----------------------------------------------------------------------------

struct CalibrationOptions {
  double target_m = 5, target_deg = 5;  // what "correct" means
  double l2 = 1.0;                      // logistic penalty on the standardised weights
  int min_queries = 50;                 // fewer calibration queries are refused
};

struct Calibration {
  std::vector<std::string> feature_names;
  LogisticModel logistic;
  IsotonicModel isotonic;
  double target_m = 5, target_deg = 5;
  std::string backend;      // sift | separate | rim
  std::string fingerprint;  // the backend's model fingerprint (as the index records it)
  // FeatureBackend::ModelDescription of the calibration run (rim: weights fingerprint, input,
  // keypoints, precision; no file path, so a checkpoint and its export agree); empty for backends
  // that report none and in files written before it was recorded.
  std::map<std::string, std::string> model;
  std::map<std::string, double> pipeline;  // localize options of the calibration run (k, px, ...)
  int queries = 0;                         // calibration queries (posed or not)
  int posed = 0;                           // of which with a pose (the ones the models saw)
  double positive_rate = 0;                // fraction of all queries within the target
  double in_sample_ece = 0, in_sample_brier = 0;  // over all calibration queries

  // The calibrated probability; 0 for a query without a pose.
  double Probability(const ConfidenceFeatures& f) const;
  void Save(const std::string& path) const;          // JSON, atomic
  static Calibration Load(const std::string& path);  // throws naming the file and the problem
  std::string ToJson() const;                        // the file's text
  // Parses and checks the file's text; `what` names it in errors ("calibration <what>: ...").
  static Calibration FromJson(const std::string& text, const std::string& what);
};

// Fits the calibration on features and 0 / 1 labels (a label 1 needs a pose). Refuses fewer than
// options.min_queries queries and a single class (all within the target or none; also when every
// posed query is on one side, since then nothing separates them). Sets everything but backend,
// fingerprint and pipeline.
Calibration FitCalibration(const std::vector<ConfidenceFeatures>& features,
                           const std::vector<int>& correct, const CalibrationOptions& options,
                           const std::vector<std::string>& names = ConfidenceFeatureNames());

// "" when `c` applies to this backend, model and target error; otherwise what differs, e.g.
// "the calibration was fitted for backend rim, this run uses sift". The model: when both `c.model`
// and `model` (the run's FeatureBackend::ModelDescription) are known they are compared entry by
// entry (the first difference named: weights, input, keypoints, precision) and the index
// fingerprint is not (it also hashes the model file's path and bytes, which differ between a
// checkpoint and its export); otherwise the fingerprints are compared. Empty fingerprints are not
// compared.
std::string CalibrationMismatch(const Calibration& c, const std::string& backend,
                                const std::string& fingerprint, double target_m, double target_deg,
                                const std::map<std::string, std::string>& model = {});
// "" when the two model descriptions agree on every entry either has; otherwise the first
// difference: "input 112x112 (this run: 56x56)".
std::string ModelDescriptionMismatch(const std::map<std::string, std::string>& fitted,
                                     const std::map<std::string, std::string>& run);

// ---- Metrics --------------------------------------------------------------------------------

// Queries sorted by score, highest first; accepting the first i of n gives coverage i / n and
// precision correct_i / i. Equal scores are one group: inside it the correct count grows linearly
// (the expectation over the group's orders), so the curve does not depend on the input order.
struct PrecisionCoverage {
  std::vector<double> coverage, precision;  // i / n and precision, i = 1..n
  double auc = 0;               // area under the step curve over coverage [0, 1]: mean of precision
  double at_25 = 0, at_50 = 0;  // precision at 25 % / 50 % coverage (PrecisionAt)
  double base_rate = 0;         // precision at 100 % coverage (always accept)
  // Precision when accepting the ceil(c * n) (at least 1) highest-scored queries.
  double PrecisionAt(double c) const;
};
PrecisionCoverage ComputePrecisionCoverage(const std::vector<double>& score,
                                           const std::vector<int>& correct);

// Expected calibration error with `bins` equal-mass bins of the probabilities sorted ascending
// (bin b holds queries [b n / bins, (b + 1) n / bins)): sum over bins of n_b / n |mean p - mean y|.
double ExpectedCalibrationError(const std::vector<double>& probability,
                                const std::vector<int>& correct, int bins = 10);
// The reliability diagram's points: per equal-mass bin (as ExpectedCalibrationError), its size,
// mean probability and fraction correct. Empty bins (n < bins) are left out.
struct ReliabilityBin {
  int count = 0;
  double mean_probability = 0, fraction_correct = 0;
};
std::vector<ReliabilityBin> ReliabilityBins(const std::vector<double>& probability,
                                            const std::vector<int>& correct, int bins = 10);
// Mean of (p - y)^2.
double BrierScore(const std::vector<double>& probability, const std::vector<int>& correct);

// One row of a confidence evaluation: a score's precision-coverage curve and, for probabilities,
// its ECE and Brier score (NaN for raw scores).
struct ScoreEvaluation {
  std::string name;
  PrecisionCoverage curve;
  double ece = 0, brier = 0;
};
ScoreEvaluation EvaluateScore(const std::string& name, const std::vector<double>& score,
                              const std::vector<int>& correct, bool is_probability);

// The confidence evaluation of a run with ground truth: one row per score, "confidence" (when
// `calibration` is given; its target error labels the queries), "pnp_inliers" and
// "pnp_inlier_ratio" (the baselines), all over every result (no pose: score 0, wrong). Without a
// calibration the queries are labelled at target_m / target_deg.
struct ConfidenceEvaluation {
  double target_m = 5, target_deg = 5;
  int queries = 0;
  std::vector<int> correct;  // per result
  std::vector<ScoreEvaluation> rows;
  std::vector<ReliabilityBin> reliability;  // of the confidence (empty without a calibration)
};
ConfidenceEvaluation EvaluateConfidence(const std::vector<QueryResult>& results,
                                        const std::vector<ViewRow>& views,
                                        const Calibration* calibration, double target_m = 5,
                                        double target_deg = 5);

// The baselines a user has without a calibration: the raw PnP inlier count and inlier ratio (0
// for a query without a pose).
double RawInlierScore(const QueryResult& r);
double RawInlierRatioScore(const QueryResult& r);

}  // namespace rim::localize
