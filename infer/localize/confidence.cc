#include "infer/localize/confidence.h"

#include <Eigen/Dense>

#include <algorithm>
#include <cmath>
#include <limits>
#include <nlohmann/json.hpp>
#include <numeric>
#include <sstream>

#include "data/core/check.h"
#include "data/core/fs.h"
#include "data/db/database.h"
#include "infer/localize/localizer.h"

namespace rim::localize {
namespace {

constexpr double kRadToDeg = 180.0 / M_PI;
constexpr const char* kFormat = "rim-confidence-calibration";
constexpr int kVersion = 1;

double Sigmoid(double z) {
  return z >= 0 ? 1.0 / (1.0 + std::exp(-z)) : std::exp(z) / (1.0 + std::exp(z));
}

// log(1 + exp(z)), stable.
double Softplus(double z) { return z > 0 ? z + std::log1p(std::exp(-z)) : std::log1p(std::exp(z)); }

void CheckLabels(const std::vector<int>& y, size_t n, const char* what) {
  RIM_CHECK(y.size() == n) << what << ": " << y.size() << " labels for " << n << " scores";
  for (int v : y) RIM_CHECK(v == 0 || v == 1) << what << ": labels must be 0 or 1, got " << v;
}

std::string Num(double v) {
  std::ostringstream s;
  s << v;
  return s.str();
}

}  // namespace

const std::vector<std::string>& ConfidenceFeatureNames() {
  static const std::vector<std::string> names = {
      "log1p_pnp_inliers",           // RANSAC-PnP inliers
      "pnp_inlier_ratio",            // PnP inliers / 2D-3D correspondences
      "log1p_top1_inliers",          // fundamental inliers of the re-ranked Top-1
      "log1p_inlier_margin",         // log1p(max(0, inliers_1 - inliers_2)) after re-ranking
      "runner_up_inlier_ratio",      // (inliers_2 + 1) / (inliers_1 + 1)
      "top1_similarity",             // retrieval score of the re-ranked Top-1
      "similarity_gap",              // its score minus the best other retrieved score
      "log1p_reprojection_rmse_px",  // PnP reprojection RMSE over the inliers
      "log1p_reprojection_median_px",
      "inlier_bbox_fraction",   // bounding box of the PnP inliers / image area
      "log1p_top1_distance_m",  // PnP camera centre to the Top-1 view's camera centre
  };
  return names;
}

ConfidenceFeatures ExtractConfidenceFeatures(const QueryResult& r,
                                             const std::vector<ViewRow>& views) {
  ConfidenceFeatures f;
  if (!r.ok || r.reranked.empty()) return f;
  f.posed = true;
  const Candidate& top1 = r.reranked.front();
  RIM_CHECK(top1.view >= 0 && static_cast<size_t>(top1.view) < views.size())
      << "confidence: query " << r.id << ": Top-1 view " << top1.view << " is not in the database ("
      << views.size() << " views)";
  const double inl1 = std::max(0, r.verified_inliers);
  const double inl2 =
      r.reranked.size() > 1 && r.reranked[1].verified ? std::max(0, r.reranked[1].inliers) : 0.0;
  double best_other = -std::numeric_limits<double>::infinity();
  for (const auto& c : r.retrieved)
    if (c.view != top1.view) best_other = std::max(best_other, double(c.score));
  const double gap = std::isfinite(best_other) ? top1.score - best_other : 0.0;
  const double distance =
      (r.ecef_from_cam.translation - views[top1.view].ecef_from_cam.translation).norm();
  f.values = {std::log1p(std::max(0, r.pnp_inliers)),
              r.pnp_inlier_ratio(),
              std::log1p(inl1),
              std::log1p(std::max(0.0, inl1 - inl2)),
              (inl2 + 1) / (inl1 + 1),
              top1.score,
              gap,
              std::log1p(std::max(0.0, r.reprojection_rmse_px)),
              std::log1p(std::max(0.0, r.reprojection_median_px)),
              r.inlier_bbox_fraction,
              std::log1p(distance)};
  for (double& v : f.values)
    if (!std::isfinite(v)) v = 0;  // a degenerate statistic carries no information
  return f;
}

bool WithinTarget(const QueryResult& r, double max_m, double max_deg) {
  RIM_CHECK(r.ground_truth) << "query " << r.id << " has no ground-truth pose";
  if (!r.ok) return false;
  const double e_m = (r.ecef_from_cam.translation - r.ground_truth->translation).norm();
  const Eigen::Quaterniond d = r.ecef_from_cam.rotation.conjugate() * r.ground_truth->rotation;
  const double e_deg = 2.0 * std::atan2(d.vec().norm(), std::abs(d.w())) * kRadToDeg;
  return e_m <= max_m && e_deg <= max_deg;
}

double RawInlierScore(const QueryResult& r) { return r.ok ? r.pnp_inliers : 0.0; }
double RawInlierRatioScore(const QueryResult& r) { return r.ok ? r.pnp_inlier_ratio() : 0.0; }

// ---- Logistic regression ----------------------------------------------------------------------

double LogisticModel::Score(const std::vector<double>& x) const {
  RIM_CHECK(x.size() == weights.size())
      << "logistic model: " << x.size() << " features, the model has " << weights.size();
  double z = bias;
  for (size_t j = 0; j < x.size(); ++j) z += weights[j] * (x[j] - mean[j]) / stddev[j];
  return z;
}

double LogisticModel::Probability(const std::vector<double>& x) const { return Sigmoid(Score(x)); }

LogisticModel FitLogistic(const std::vector<std::vector<double>>& x, const std::vector<int>& y,
                          double l2) {
  RIM_CHECK(!x.empty()) << "logistic regression: no samples";
  RIM_CHECK(l2 >= 0 && std::isfinite(l2)) << "logistic regression: l2 must be >= 0, got " << l2;
  CheckLabels(y, x.size(), "logistic regression");
  const size_t n = x.size(), d = x.front().size();
  LogisticModel m;
  m.l2 = l2;
  m.mean.assign(d, 0.0);
  m.stddev.assign(d, 0.0);
  for (const auto& row : x) {
    RIM_CHECK(row.size() == d) << "logistic regression: rows of " << row.size() << " and " << d
                               << " features";
    for (size_t j = 0; j < d; ++j) {
      RIM_CHECK(std::isfinite(row[j])) << "logistic regression: feature " << j << " is not finite";
      m.mean[j] += row[j] / double(n);
    }
  }
  for (const auto& row : x)
    for (size_t j = 0; j < d; ++j) m.stddev[j] += (row[j] - m.mean[j]) * (row[j] - m.mean[j]);
  for (size_t j = 0; j < d; ++j) {
    m.stddev[j] = std::sqrt(m.stddev[j] / double(n));
    if (!(m.stddev[j] > 1e-12)) m.stddev[j] = 1;  // a constant feature: weight stays ~0
  }
  // Design matrix: intercept column, then the standardised features.
  Eigen::MatrixXd a(n, d + 1);
  Eigen::VectorXd t(n);
  for (size_t i = 0; i < n; ++i) {
    a(i, 0) = 1;
    for (size_t j = 0; j < d; ++j) a(i, j + 1) = (x[i][j] - m.mean[j]) / m.stddev[j];
    t(i) = y[i];
  }
  Eigen::VectorXd penalty = Eigen::VectorXd::Constant(d + 1, l2);
  penalty(0) = 1e-9;  // the bias is not shrunk (a tiny ridge keeps one class solvable)
  auto objective = [&](const Eigen::VectorXd& beta) {
    const Eigen::VectorXd z = a * beta;
    double f = 0;
    for (size_t i = 0; i < n; ++i) f += Softplus(z(i)) - t(i) * z(i);
    return f + 0.5 * beta.dot(penalty.cwiseProduct(beta));
  };
  Eigen::VectorXd beta = Eigen::VectorXd::Zero(d + 1);
  double f = objective(beta);
  for (m.iterations = 0; m.iterations < 100; ++m.iterations) {
    const Eigen::VectorXd z = a * beta;
    Eigen::VectorXd p(n), w(n);
    for (size_t i = 0; i < n; ++i) {
      p(i) = Sigmoid(z(i));
      w(i) = std::max(p(i) * (1 - p(i)), 1e-12);
    }
    const Eigen::VectorXd g = a.transpose() * (p - t) + penalty.cwiseProduct(beta);
    Eigen::MatrixXd h = a.transpose() * w.asDiagonal() * a;
    h.diagonal() += penalty;
    const Eigen::VectorXd step = h.ldlt().solve(g);
    double s = 1;
    Eigen::VectorXd next = beta - step;
    double fn = objective(next);
    while (fn > f && s > 1e-8) {  // damped Newton: halve until the objective does not rise
      s *= 0.5;
      next = beta - s * step;
      fn = objective(next);
    }
    const double change = (next - beta).cwiseAbs().maxCoeff();
    beta = next;
    f = fn;
    if (change < 1e-10) break;
  }
  m.bias = beta(0);
  m.weights.assign(beta.data() + 1, beta.data() + 1 + d);
  return m;
}

// ---- Isotonic regression ----------------------------------------------------------------------

std::vector<double> PoolAdjacentViolators(const std::vector<double>& y,
                                          const std::vector<double>& w) {
  RIM_CHECK(w.empty() || w.size() == y.size())
      << "pool-adjacent-violators: " << w.size() << " weights for " << y.size() << " values";
  struct Block {
    double sum_wy, sum_w;
    size_t count;
    double value() const { return sum_wy / sum_w; }
  };
  std::vector<Block> blocks;
  for (size_t i = 0; i < y.size(); ++i) {
    const double wi = w.empty() ? 1.0 : w[i];
    RIM_CHECK(wi > 0) << "pool-adjacent-violators: weights must be positive";
    blocks.push_back({wi * y[i], wi, 1});
    while (blocks.size() > 1 && blocks[blocks.size() - 2].value() > blocks.back().value()) {
      Block& prev = blocks[blocks.size() - 2];
      prev.sum_wy += blocks.back().sum_wy;
      prev.sum_w += blocks.back().sum_w;
      prev.count += blocks.back().count;
      blocks.pop_back();
    }
  }
  std::vector<double> out;
  out.reserve(y.size());
  for (const Block& b : blocks) out.insert(out.end(), b.count, b.value());
  return out;
}

double IsotonicModel::Predict(double score) const {
  RIM_CHECK(!x.empty() && x.size() == y.size()) << "isotonic model: no breakpoints";
  if (score <= x.front()) return y.front();
  if (score >= x.back()) return y.back();
  const size_t hi = static_cast<size_t>(std::upper_bound(x.begin(), x.end(), score) - x.begin());
  const size_t lo = hi - 1;
  if (x[hi] <= x[lo]) return y[hi];
  const double u = (score - x[lo]) / (x[hi] - x[lo]);
  return y[lo] + u * (y[hi] - y[lo]);
}

IsotonicModel FitIsotonic(const std::vector<double>& score, const std::vector<int>& label) {
  RIM_CHECK(!score.empty()) << "isotonic regression: no samples";
  CheckLabels(label, score.size(), "isotonic regression");
  std::vector<size_t> order(score.size());
  std::iota(order.begin(), order.end(), 0);
  std::stable_sort(order.begin(), order.end(),
                   [&](size_t a, size_t b) { return score[a] < score[b]; });
  // Equal scores first become one weighted point.
  std::vector<double> xs, ys, ws;
  for (size_t k = 0; k < order.size(); ++k) {
    const double s = score[order[k]];
    RIM_CHECK(std::isfinite(s)) << "isotonic regression: a score is not finite";
    if (xs.empty() || s != xs.back()) {
      xs.push_back(s);
      ys.push_back(0);
      ws.push_back(0);
    }
    ys.back() += label[order[k]];
    ws.back() += 1;
  }
  for (size_t k = 0; k < ys.size(); ++k) ys[k] /= ws[k];
  const std::vector<double> fit = PoolAdjacentViolators(ys, ws);
  // Breakpoints: the lowest and highest score of each pooled block.
  IsotonicModel m;
  for (size_t k = 0; k < fit.size(); ++k) {
    const bool first = k == 0 || fit[k] != fit[k - 1];
    const bool last = k + 1 == fit.size() || fit[k + 1] != fit[k];
    if (first || last) {
      m.x.push_back(xs[k]);
      m.y.push_back(fit[k]);
    }
  }
  return m;
}

// ---- Calibration ------------------------------------------------------------------------------

double Calibration::Probability(const ConfidenceFeatures& f) const {
  if (!f.posed) return 0.0;
  RIM_CHECK(f.values.size() == feature_names.size())
      << "calibration: " << f.values.size() << " features, the calibration has "
      << feature_names.size();
  return std::clamp(isotonic.Predict(logistic.Score(f.values)), 0.0, 1.0);
}

Calibration FitCalibration(const std::vector<ConfidenceFeatures>& features,
                           const std::vector<int>& correct, const CalibrationOptions& options,
                           const std::vector<std::string>& names) {
  RIM_CHECK(options.target_m > 0 && std::isfinite(options.target_m))
      << "calibration: the target error must be positive metres, got " << options.target_m;
  RIM_CHECK(options.target_deg > 0 && std::isfinite(options.target_deg))
      << "calibration: the target error must be positive degrees, got " << options.target_deg;
  CheckLabels(correct, features.size(), "calibration");
  const int n = static_cast<int>(features.size());
  RIM_CHECK(n >= options.min_queries)
      << "calibration needs at least " << options.min_queries << " queries with ground truth, got "
      << n << " (calibrate on a whole flight that is not the test flight)";
  std::vector<std::vector<double>> x;
  std::vector<int> y;
  int positives = 0;
  for (int i = 0; i < n; ++i) {
    RIM_CHECK(features[i].posed || !correct[i])
        << "calibration: query " << i << " is labelled correct but has no pose";
    positives += correct[i];
    if (!features[i].posed) continue;
    RIM_CHECK(features[i].values.size() == names.size())
        << "calibration: query " << i << " has " << features[i].values.size() << " features, "
        << names.size() << " names";
    x.push_back(features[i].values);
    y.push_back(correct[i]);
  }
  const std::string target = Num(options.target_m) + " m / " + Num(options.target_deg) + " deg";
  RIM_CHECK(positives > 0) << "calibration: none of the " << n << " queries is within " << target
                           << " (a single class: nothing to calibrate; check the ground truth, "
                              "the target error or the models)";
  const int posed = static_cast<int>(x.size());
  const int posed_wrong = posed - positives;
  RIM_CHECK(posed_wrong > 0) << "calibration: every one of the " << posed
                             << " posed queries is within " << target
                             << " (a single class among the poses: nothing separates right from "
                                "wrong; calibrate on a harder flight or a tighter target)";
  Calibration c;
  c.feature_names = names;
  c.target_m = options.target_m;
  c.target_deg = options.target_deg;
  c.queries = n;
  c.posed = posed;
  c.positive_rate = double(positives) / n;
  c.logistic = FitLogistic(x, y, options.l2);
  std::vector<double> scores;
  for (const auto& row : x) scores.push_back(c.logistic.Score(row));
  c.isotonic = FitIsotonic(scores, y);
  std::vector<double> p;
  for (const auto& f : features) p.push_back(c.Probability(f));
  c.in_sample_ece = ExpectedCalibrationError(p, correct);
  c.in_sample_brier = BrierScore(p, correct);
  return c;
}

std::string Calibration::ToJson() const {
  nlohmann::json j = {
      {"format", kFormat},
      {"version", kVersion},
      {"backend", backend},
      {"fingerprint", fingerprint},
      {"target", {{"m", target_m}, {"deg", target_deg}}},
      {"pipeline", pipeline},
      {"features", feature_names},
      {"logistic",
       {{"mean", logistic.mean},
        {"std", logistic.stddev},
        {"weights", logistic.weights},
        {"bias", logistic.bias},
        {"l2", logistic.l2},
        {"iterations", logistic.iterations}}},
      {"isotonic", {{"x", isotonic.x}, {"y", isotonic.y}}},
      {"queries", queries},
      {"posed", posed},
      {"positive_rate", positive_rate},
      {"in_sample", {{"ece", in_sample_ece}, {"brier", in_sample_brier}}},
  };
  if (!model.empty()) j["model"] = model;
  return j.dump(2) + "\n";
}

void Calibration::Save(const std::string& path) const { WriteFileAtomic(path, ToJson()); }

Calibration Calibration::Load(const std::string& path) {
  return FromJson(ReadFileToString(path), path);
}

Calibration Calibration::FromJson(const std::string& text, const std::string& path) {
  Calibration c;
  try {
    const nlohmann::json j = nlohmann::json::parse(text);
    RIM_CHECK(j.value("format", std::string()) == kFormat)
        << "calibration " << path << ": not a confidence calibration (format '"
        << j.value("format", std::string()) << "', expected '" << kFormat << "')";
    RIM_CHECK(j.at("version").get<int>() == kVersion)
        << "calibration " << path << ": version " << j.at("version").get<int>()
        << ", this build reads " << kVersion;
    c.backend = j.at("backend").get<std::string>();
    c.fingerprint = j.value("fingerprint", std::string());
    c.model = j.value("model", std::map<std::string, std::string>());
    c.target_m = j.at("target").at("m").get<double>();
    c.target_deg = j.at("target").at("deg").get<double>();
    c.pipeline = j.value("pipeline", std::map<std::string, double>());
    c.feature_names = j.at("features").get<std::vector<std::string>>();
    const auto& l = j.at("logistic");
    c.logistic.mean = l.at("mean").get<std::vector<double>>();
    c.logistic.stddev = l.at("std").get<std::vector<double>>();
    c.logistic.weights = l.at("weights").get<std::vector<double>>();
    c.logistic.bias = l.at("bias").get<double>();
    c.logistic.l2 = l.value("l2", 1.0);
    c.logistic.iterations = l.value("iterations", 0);
    c.isotonic.x = j.at("isotonic").at("x").get<std::vector<double>>();
    c.isotonic.y = j.at("isotonic").at("y").get<std::vector<double>>();
    c.queries = j.value("queries", 0);
    c.posed = j.value("posed", 0);
    c.positive_rate = j.value("positive_rate", 0.0);
    if (j.contains("in_sample")) {
      c.in_sample_ece = j["in_sample"].value("ece", 0.0);
      c.in_sample_brier = j["in_sample"].value("brier", 0.0);
    }
  } catch (const nlohmann::json::exception& e) {
    RIM_FAIL() << "calibration " << path << ": malformed JSON: " << e.what();
  }
  const size_t d = c.feature_names.size();
  RIM_CHECK(c.logistic.mean.size() == d && c.logistic.stddev.size() == d &&
            c.logistic.weights.size() == d)
      << "calibration " << path << ": " << d << " features but " << c.logistic.mean.size() << " / "
      << c.logistic.stddev.size() << " / " << c.logistic.weights.size() << " means/stds/weights";
  for (size_t k = 0; k < d; ++k)
    RIM_CHECK(c.logistic.stddev[k] > 0 && std::isfinite(c.logistic.weights[k]))
        << "calibration " << path << ": feature " << c.feature_names[k]
        << " has a non-positive std or a non-finite weight";
  RIM_CHECK(!c.isotonic.x.empty() && c.isotonic.x.size() == c.isotonic.y.size())
      << "calibration " << path << ": the isotonic map needs as many x as y breakpoints (>= 1)";
  for (size_t k = 0; k < c.isotonic.x.size(); ++k) {
    RIM_CHECK(c.isotonic.y[k] >= 0 && c.isotonic.y[k] <= 1)
        << "calibration " << path << ": isotonic value " << c.isotonic.y[k] << " outside [0, 1]";
    RIM_CHECK(k == 0 ||
              (c.isotonic.x[k] >= c.isotonic.x[k - 1] && c.isotonic.y[k] >= c.isotonic.y[k - 1]))
        << "calibration " << path << ": the isotonic map is not non-decreasing at breakpoint " << k;
  }
  RIM_CHECK(c.target_m > 0 && c.target_deg > 0)
      << "calibration " << path << ": the target error must be positive";
  return c;
}

std::string ModelDescriptionMismatch(const std::map<std::string, std::string>& fitted,
                                     const std::map<std::string, std::string>& run) {
  for (const auto& [key, value] : fitted) {
    const auto it = run.find(key);
    const std::string other = it == run.end() ? "not known" : it->second;
    if (other != value) return key + " " + value + " (this run: " + other + ")";
  }
  for (const auto& [key, value] : run)
    if (!fitted.count(key)) return key + " not recorded (this run: " + value + ")";
  return "";
}

std::string CalibrationMismatch(const Calibration& c, const std::string& backend,
                                const std::string& fingerprint, double target_m, double target_deg,
                                const std::map<std::string, std::string>& model) {
  if (c.backend != backend)
    return "the calibration was fitted for backend " + c.backend + ", this run uses " + backend;
  if (!c.model.empty() && !model.empty()) {
    const std::string m = ModelDescriptionMismatch(c.model, model);
    if (!m.empty()) return "the calibration was fitted for another " + backend + " model: " + m;
  } else if (!c.fingerprint.empty() && !fingerprint.empty() && c.fingerprint != fingerprint) {
    return "the calibration was fitted for another " + backend + " model (fingerprint " +
           c.fingerprint + ", this run's model has " + fingerprint + ")";
  }
  auto same = [](double a, double b) {
    return std::abs(a - b) <= 1e-9 * std::max(1.0, std::abs(b));
  };
  if (!same(c.target_m, target_m) || !same(c.target_deg, target_deg))
    return "the calibration was fitted for a target error of " + Num(c.target_m) + " m / " +
           Num(c.target_deg) + " deg, this run asks for " + Num(target_m) + " m / " +
           Num(target_deg) + " deg";
  const std::vector<std::string>& names = ConfidenceFeatureNames();
  if (c.feature_names != names)
    return "the calibration uses other features than this build (" +
           std::to_string(c.feature_names.size()) + " vs " + std::to_string(names.size()) +
           "): fit it again with rim calibrate";
  return "";
}

// ---- Metrics ----------------------------------------------------------------------------------

double PrecisionCoverage::PrecisionAt(double c) const {
  RIM_CHECK(!precision.empty()) << "precision-coverage: no queries";
  RIM_CHECK(c >= 0 && c <= 1) << "precision-coverage: coverage must be in [0, 1], got " << c;
  const size_t n = precision.size();
  size_t m = static_cast<size_t>(std::ceil(c * double(n) - 1e-9));
  m = std::clamp<size_t>(m, 1, n);
  return precision[m - 1];
}

PrecisionCoverage ComputePrecisionCoverage(const std::vector<double>& score,
                                           const std::vector<int>& correct) {
  CheckLabels(correct, score.size(), "precision-coverage");
  PrecisionCoverage pc;
  const size_t n = score.size();
  if (n == 0) return pc;
  std::vector<size_t> order(n);
  std::iota(order.begin(), order.end(), 0);
  std::stable_sort(order.begin(), order.end(),
                   [&](size_t a, size_t b) { return score[a] > score[b]; });
  double correct_before = 0;
  size_t start = 0;
  while (start < n) {
    size_t end = start + 1;
    while (end < n && score[order[end]] == score[order[start]]) ++end;
    double group_correct = 0;
    for (size_t k = start; k < end; ++k) group_correct += correct[order[k]];
    const double size = double(end - start);
    for (size_t k = start; k < end; ++k) {
      const double accepted = double(k + 1);
      const double c = correct_before + group_correct * double(k + 1 - start) / size;
      pc.coverage.push_back(accepted / double(n));
      pc.precision.push_back(c / accepted);
    }
    correct_before += group_correct;
    start = end;
  }
  pc.auc = std::accumulate(pc.precision.begin(), pc.precision.end(), 0.0) / double(n);
  pc.at_25 = pc.PrecisionAt(0.25);
  pc.at_50 = pc.PrecisionAt(0.5);
  pc.base_rate = pc.precision.back();
  return pc;
}

std::vector<ReliabilityBin> ReliabilityBins(const std::vector<double>& probability,
                                            const std::vector<int>& correct, int bins) {
  CheckLabels(correct, probability.size(), "calibration error");
  RIM_CHECK(bins >= 1) << "calibration error: bins must be >= 1, got " << bins;
  const size_t n = probability.size();
  RIM_CHECK(n > 0) << "calibration error: no queries";
  std::vector<size_t> order(n);
  std::iota(order.begin(), order.end(), 0);
  std::stable_sort(order.begin(), order.end(),
                   [&](size_t a, size_t b) { return probability[a] < probability[b]; });
  std::vector<ReliabilityBin> out;
  for (int b = 0; b < bins; ++b) {
    const size_t lo = size_t(b) * n / size_t(bins), hi = size_t(b + 1) * n / size_t(bins);
    if (hi <= lo) continue;
    double sp = 0, sy = 0;
    for (size_t k = lo; k < hi; ++k) {
      sp += probability[order[k]];
      sy += correct[order[k]];
    }
    ReliabilityBin bin;
    bin.count = static_cast<int>(hi - lo);
    bin.mean_probability = sp / bin.count;
    bin.fraction_correct = sy / bin.count;
    out.push_back(bin);
  }
  return out;
}

double ExpectedCalibrationError(const std::vector<double>& probability,
                                const std::vector<int>& correct, int bins) {
  double ece = 0;
  for (const ReliabilityBin& b : ReliabilityBins(probability, correct, bins))
    ece += b.count * std::abs(b.mean_probability - b.fraction_correct);  // n_b |mean p - mean y|
  return ece / double(probability.size());
}

double BrierScore(const std::vector<double>& probability, const std::vector<int>& correct) {
  CheckLabels(correct, probability.size(), "Brier score");
  RIM_CHECK(!probability.empty()) << "Brier score: no queries";
  double s = 0;
  for (size_t i = 0; i < probability.size(); ++i)
    s += (probability[i] - correct[i]) * (probability[i] - correct[i]);
  return s / double(probability.size());
}

ScoreEvaluation EvaluateScore(const std::string& name, const std::vector<double>& score,
                              const std::vector<int>& correct, bool is_probability) {
  ScoreEvaluation e;
  e.name = name;
  e.curve = ComputePrecisionCoverage(score, correct);
  e.ece = is_probability ? ExpectedCalibrationError(score, correct) : NAN;
  e.brier = is_probability ? BrierScore(score, correct) : NAN;
  return e;
}

ConfidenceEvaluation EvaluateConfidence(const std::vector<QueryResult>& results,
                                        const std::vector<ViewRow>& views,
                                        const Calibration* calibration, double target_m,
                                        double target_deg) {
  ConfidenceEvaluation e;
  e.target_m = calibration ? calibration->target_m : target_m;
  e.target_deg = calibration ? calibration->target_deg : target_deg;
  e.queries = static_cast<int>(results.size());
  RIM_CHECK(!results.empty()) << "confidence evaluation: no queries";
  std::vector<double> p, inliers, ratio;
  for (const QueryResult& r : results) {
    e.correct.push_back(WithinTarget(r, e.target_m, e.target_deg));
    if (calibration) p.push_back(calibration->Probability(ExtractConfidenceFeatures(r, views)));
    inliers.push_back(RawInlierScore(r));
    ratio.push_back(RawInlierRatioScore(r));
  }
  if (calibration) {
    e.rows.push_back(EvaluateScore("confidence", p, e.correct, true));
    e.reliability = ReliabilityBins(p, e.correct);
  }
  e.rows.push_back(EvaluateScore("pnp_inliers", inliers, e.correct, false));
  e.rows.push_back(EvaluateScore("pnp_inlier_ratio", ratio, e.correct, false));
  return e;
}

}  // namespace rim::localize
