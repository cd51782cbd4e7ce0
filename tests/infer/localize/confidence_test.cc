// The per-pose confidence (infer/localize/confidence.h): pool-adjacent-violators and the isotonic
// map against hand computations, the logistic + isotonic calibration on a planted problem whose
// answer is known, ECE / Brier / precision-coverage against hand computations, the calibration
// file's round trip, and the refusals (too few queries, one class, another backend or target,
// --min-confidence without a calibration or outside [0, 1]).
#include "infer/localize/confidence.h"

#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <random>
#include <string>
#include <vector>

#include "data/core/check.h"
#include "data/db/database.h"
#include "data/db/queries.h"
#include "infer/localize/commands.h"
#include "infer/localize/localizer.h"
#include "tests/cli_util.h"
#include "tests/test_util.h"

namespace rim::localize {
namespace {

double Sigmoid(double z) { return 1.0 / (1.0 + std::exp(-z)); }

template <typename F>
std::string ErrorOf(F f) {
  try {
    f();
  } catch (const Error& e) {
    return e.what();
  }
  return "";
}

void ExpectContains(const std::string& text, const std::string& needle) {
  EXPECT_NE(text.find(needle), std::string::npos) << "'" << text << "' lacks '" << needle << "'";
}

TEST(Isotonic, PoolAdjacentViolatorsOnHandMadeSequences) {
  // 1 | 3 2 -> 2.5 2.5 | 4 3 -> 3.5 3.5 | 5.
  const std::vector<double> a = PoolAdjacentViolators({1, 3, 2, 4, 3, 5});
  const std::vector<double> a_expected = {1, 2.5, 2.5, 3.5, 3.5, 5};
  ASSERT_EQ(a.size(), a_expected.size());
  for (size_t i = 0; i < a.size(); ++i) EXPECT_DOUBLE_EQ(a[i], a_expected[i]) << i;
  // A cascade: 3 2 -> 2.5, then 2.5 > 1 -> all three pooled at 2.
  for (double v : PoolAdjacentViolators({3, 2, 1})) EXPECT_DOUBLE_EQ(v, 2.0);
  // Weights: (3 * 1 + 1 * 0) / 4.
  for (double v : PoolAdjacentViolators({1, 0}, {3, 1})) EXPECT_DOUBLE_EQ(v, 0.75);
  // Already monotone: unchanged.
  const std::vector<double> m = PoolAdjacentViolators({0, 0.2, 0.2, 1});
  EXPECT_EQ(m, (std::vector<double>{0, 0.2, 0.2, 1}));
}

TEST(Isotonic, FitOnLabelsGivesTheHandComputedMap) {
  // Labels in score order 0 | 1 0 | 1 1 0: PAV gives 0, 1/2, 1/2, 2/3, 2/3, 2/3.
  const IsotonicModel m = FitIsotonic({5, 1, 0, 3, 2, 4}, {0, 1, 0, 1, 0, 1});
  const std::vector<double> x = {0, 1, 2, 3, 5}, y = {0, 0.5, 0.5, 2.0 / 3, 2.0 / 3};
  ASSERT_EQ(m.x.size(), x.size());
  for (size_t i = 0; i < x.size(); ++i) {
    EXPECT_DOUBLE_EQ(m.x[i], x[i]) << i;
    EXPECT_DOUBLE_EQ(m.y[i], y[i]) << i;
  }
  EXPECT_DOUBLE_EQ(m.Predict(-3), 0);
  EXPECT_DOUBLE_EQ(m.Predict(1.5), 0.5);
  EXPECT_NEAR(m.Predict(2.5), 0.5 + 0.5 * (2.0 / 3 - 0.5), 1e-12);  // linear between blocks
  EXPECT_DOUBLE_EQ(m.Predict(9), 2.0 / 3);
  // Equal scores are pooled before PAV.
  const IsotonicModel tie = FitIsotonic({1, 1}, {0, 1});
  EXPECT_DOUBLE_EQ(tie.Predict(1), 0.5);
}

TEST(Isotonic, OutputIsMonotone) {
  std::mt19937_64 rng(7);
  std::normal_distribution<double> n(0, 1);
  std::vector<double> s;
  std::vector<int> y;
  for (int i = 0; i < 500; ++i) {
    s.push_back(n(rng));
    y.push_back(std::uniform_real_distribution<double>(0, 1)(rng) < Sigmoid(s.back()));
  }
  const IsotonicModel m = FitIsotonic(s, y);
  double last = -1;
  for (double v = -4; v <= 4; v += 0.01) {
    const double p = m.Predict(v);
    EXPECT_GE(p, last - 1e-15);
    EXPECT_GE(p, 0);
    EXPECT_LE(p, 1);
    last = p;
  }
}

// Features x1, x2, x3 ~ N(0, 1) and P(correct) = sigmoid(0.5 + 2 x1 - x2): x3 is noise.
struct Planted {
  std::vector<ConfidenceFeatures> features;
  std::vector<int> correct;
  std::vector<double> truth;  // the true probability
};
Planted MakePlanted(int n, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> g(0, 1);
  std::uniform_real_distribution<double> u(0, 1);
  Planted p;
  for (int i = 0; i < n; ++i) {
    ConfidenceFeatures f;
    f.posed = true;
    for (int j = 0; j < 3; ++j) f.values.push_back(g(rng));
    const double t = Sigmoid(0.5 + 2 * f.values[0] - f.values[1]);
    p.features.push_back(f);
    p.truth.push_back(t);
    p.correct.push_back(u(rng) < t);
  }
  return p;
}
const std::vector<std::string> kPlantedNames = {"x1", "x2", "x3"};

TEST(Logistic, RecoversThePlantedWeights) {
  const Planted p = MakePlanted(20000, 1);
  std::vector<std::vector<double>> x;
  for (const auto& f : p.features) x.push_back(f.values);
  const LogisticModel m = FitLogistic(x, p.correct, 1.0);
  ASSERT_EQ(m.weights.size(), 3u);
  // On the raw scale w_j / std_j; the standardisation's std is ~1 here.
  const double w1 = m.weights[0] / m.stddev[0], w2 = m.weights[1] / m.stddev[1],
               w3 = m.weights[2] / m.stddev[2];
  EXPECT_NEAR(w1, 2.0, 0.12);
  EXPECT_NEAR(w2, -1.0, 0.08);
  EXPECT_NEAR(w3, 0.0, 0.06);
  EXPECT_NEAR(w1 / w2, -2.0, 0.15);
  const double bias_raw = m.bias - w1 * m.mean[0] - w2 * m.mean[1] - w3 * m.mean[2];
  EXPECT_NEAR(bias_raw, 0.5, 0.08);
  EXPECT_LT(m.iterations, 30);
  // Deterministic: the same data gives the same model.
  const LogisticModel again = FitLogistic(x, p.correct, 1.0);
  EXPECT_EQ(again.weights, m.weights);
  EXPECT_EQ(again.bias, m.bias);
}

TEST(Logistic, SeparableDataStaysFinite) {
  std::vector<std::vector<double>> x;
  std::vector<int> y;
  for (int i = 0; i < 60; ++i) {
    x.push_back({double(i)});
    y.push_back(i >= 30);
  }
  const LogisticModel m = FitLogistic(x, y, 1.0);
  EXPECT_TRUE(std::isfinite(m.weights[0]));
  EXPECT_GT(m.weights[0], 0);
  EXPECT_GT(m.Probability({59}), 0.9);
  EXPECT_LT(m.Probability({0}), 0.1);
}

TEST(Calibration, CalibratedProbabilitiesMatchThePlantedOnes) {
  const Planted fit = MakePlanted(20000, 2);
  CalibrationOptions o;
  const Calibration c = FitCalibration(fit.features, fit.correct, o, kPlantedNames);
  EXPECT_EQ(c.queries, 20000);
  EXPECT_EQ(c.posed, 20000);
  // Fresh queries from the same law: the calibrated probability is the true one to within a few
  // points (isotonic steps on 20,000 labels).
  const Planted test = MakePlanted(4000, 3);
  double mean_abs = 0, max_abs = 0;
  std::vector<double> p;
  for (size_t i = 0; i < test.features.size(); ++i) {
    p.push_back(c.Probability(test.features[i]));
    const double e = std::abs(p.back() - test.truth[i]);
    mean_abs += e / double(test.features.size());
    max_abs = std::max(max_abs, e);
  }
  EXPECT_LT(mean_abs, 0.03);
  EXPECT_LT(max_abs, 0.15);
  EXPECT_LT(ExpectedCalibrationError(p, test.correct), 0.03);
  // The Brier score of the calibrated probabilities is close to that of the true ones.
  EXPECT_LT(BrierScore(p, test.correct), BrierScore(test.truth, test.correct) + 0.005);
  EXPECT_LT(c.in_sample_ece, 0.02);
}

TEST(Calibration, QueriesWithoutAPoseGetZero) {
  Planted p = MakePlanted(200, 4);
  for (int i = 0; i < 40; ++i) {  // 40 failures, wrong by definition
    p.features[i] = ConfidenceFeatures();
    p.correct[i] = 0;
  }
  const Calibration c = FitCalibration(p.features, p.correct, {}, kPlantedNames);
  EXPECT_EQ(c.queries, 200);
  EXPECT_EQ(c.posed, 160);
  int positives = 0;
  for (int v : p.correct) positives += v;
  EXPECT_DOUBLE_EQ(c.positive_rate, positives / 200.0);
  EXPECT_EQ(c.Probability(ConfidenceFeatures()), 0.0);
}

TEST(Calibration, RefusesTooFewQueriesAndOneClass) {
  const Planted p = MakePlanted(49, 5);
  ExpectContains(ErrorOf([&] { FitCalibration(p.features, p.correct, {}, kPlantedNames); }),
                 "at least 50 queries");
  Planted wrong = MakePlanted(60, 6);
  for (int& v : wrong.correct) v = 0;
  ExpectContains(ErrorOf([&] { FitCalibration(wrong.features, wrong.correct, {}, kPlantedNames); }),
                 "none of the 60 queries is within 5 m / 5 deg");
  Planted right = MakePlanted(60, 7);
  for (int& v : right.correct) v = 1;
  ExpectContains(ErrorOf([&] { FitCalibration(right.features, right.correct, {}, kPlantedNames); }),
                 "every one of the 60 posed queries is within");
  // A failed query (no pose) cannot be labelled correct.
  Planted bad = MakePlanted(60, 8);
  bad.features[0] = ConfidenceFeatures();
  bad.correct[0] = 1;
  ExpectContains(ErrorOf([&] { FitCalibration(bad.features, bad.correct, {}, kPlantedNames); }),
                 "labelled correct but has no pose");
}

Calibration RealFeatureCalibration() {
  const size_t d = ConfidenceFeatureNames().size();
  std::mt19937_64 rng(9);
  std::normal_distribution<double> g(0, 1);
  std::uniform_real_distribution<double> u(0, 1);
  std::vector<ConfidenceFeatures> fs;
  std::vector<int> y;
  for (int i = 0; i < 300; ++i) {
    ConfidenceFeatures f;
    f.posed = true;
    for (size_t j = 0; j < d; ++j) f.values.push_back(g(rng));
    y.push_back(u(rng) < Sigmoid(f.values[0] - f.values[10]));
    fs.push_back(f);
  }
  Calibration c = FitCalibration(fs, y, {});
  c.backend = "rim";
  c.fingerprint = "abc123";
  c.pipeline = {{"top_k", 5}, {"pnp_px", 8}};
  return c;
}

TEST(Calibration, SaveLoadRoundTrip) {
  const Calibration c = RealFeatureCalibration();
  const std::string path = test::MakeTempDir("confidence") + "/calib.json";
  c.Save(path);
  const Calibration l = Calibration::Load(path);
  EXPECT_EQ(l.feature_names, c.feature_names);
  EXPECT_EQ(l.backend, "rim");
  EXPECT_EQ(l.fingerprint, "abc123");
  EXPECT_EQ(l.pipeline, c.pipeline);
  EXPECT_EQ(l.queries, 300);
  EXPECT_EQ(l.posed, 300);
  EXPECT_DOUBLE_EQ(l.positive_rate, c.positive_rate);
  EXPECT_DOUBLE_EQ(l.target_m, 5);
  EXPECT_DOUBLE_EQ(l.target_deg, 5);
  EXPECT_DOUBLE_EQ(l.in_sample_ece, c.in_sample_ece);
  EXPECT_EQ(l.logistic.weights, c.logistic.weights);
  EXPECT_EQ(l.logistic.mean, c.logistic.mean);
  EXPECT_EQ(l.logistic.stddev, c.logistic.stddev);
  EXPECT_EQ(l.isotonic.x, c.isotonic.x);
  EXPECT_EQ(l.isotonic.y, c.isotonic.y);
  ConfidenceFeatures f;
  f.posed = true;
  f.values.assign(c.feature_names.size(), 0.3);
  EXPECT_EQ(l.Probability(f), c.Probability(f));
  EXPECT_EQ(CalibrationMismatch(l, "rim", "abc123", 5, 5), "");

  // A damaged file is refused naming it.
  const std::string broken = test::MakeTempDir("confidence-broken") + "/calib.json";
  std::ofstream(broken) << "{\"format\": \"rim-confidence-calibration\", \"version\": 1";
  ExpectContains(ErrorOf([&] { Calibration::Load(broken); }), "malformed JSON");
  Calibration down = c;
  down.isotonic.y = std::vector<double>{0.9, 0.1};
  down.isotonic.x = std::vector<double>{0, 1};
  const std::string decreasing = test::MakeTempDir("confidence-decreasing") + "/calib.json";
  down.Save(decreasing);
  ExpectContains(ErrorOf([&] { Calibration::Load(decreasing); }), "not non-decreasing");
}

TEST(Calibration, MismatchesAreNamed) {
  const Calibration c = RealFeatureCalibration();
  ExpectContains(CalibrationMismatch(c, "sift", "abc123", 5, 5),
                 "fitted for backend rim, this run uses sift");
  ExpectContains(CalibrationMismatch(c, "rim", "other", 5, 5), "another rim model");
  EXPECT_EQ(CalibrationMismatch(c, "rim", "", 5, 5), "");  // fingerprint not known yet
  ExpectContains(CalibrationMismatch(c, "rim", "abc123", 3, 5),
                 "target error of 5 m / 5 deg, this run asks for 3 m / 5 deg");
  ExpectContains(CalibrationMismatch(c, "rim", "abc123", 5, 2), "asks for 5 m / 2 deg");
  Calibration other = c;
  other.feature_names.pop_back();
  ExpectContains(CalibrationMismatch(other, "rim", "abc123", 5, 5), "other features");
}

// The model a calibration was fitted for, without the file's path: compared entry by entry when
// both sides know it, and then the index fingerprint (path and bytes) is not compared.
TEST(Calibration, ModelDescriptionsAreComparedEntryByEntry) {
  Calibration c = RealFeatureCalibration();
  c.model = {{"weights", "w1"}, {"input", "112x112"}, {"keypoints", "64"}, {"precision", "fp32"}};
  auto run = c.model;
  EXPECT_EQ(CalibrationMismatch(c, "rim", "another-path-or-archive", 5, 5, run), "");
  run["input"] = "56x56";
  ExpectContains(CalibrationMismatch(c, "rim", "abc123", 5, 5, run),
                 "another rim model: input 112x112 (this run: 56x56)");
  run = c.model;
  run["weights"] = "w2";
  ExpectContains(CalibrationMismatch(c, "rim", "abc123", 5, 5, run), "weights w1 (this run: w2)");
  run = c.model;
  run["precision"] = "bf16";
  ExpectContains(CalibrationMismatch(c, "rim", "abc123", 5, 5, run), "precision fp32");
  run = c.model;
  run.erase("keypoints");
  ExpectContains(CalibrationMismatch(c, "rim", "abc123", 5, 5, run),
                 "keypoints 64 (this run: not known)");
  // Without the run's description the fingerprints decide, as before.
  ExpectContains(CalibrationMismatch(c, "rim", "other", 5, 5), "another rim model (fingerprint");
  // The backend and the target error are checked either way.
  ExpectContains(CalibrationMismatch(c, "sift", "abc123", 5, 5, c.model), "backend rim");
  ExpectContains(CalibrationMismatch(c, "rim", "abc123", 5, 3, c.model), "asks for 5 m / 3 deg");
  // The description travels in the file and in its text.
  const std::string path = test::MakeTempDir("confidence-model") + "/calib.json";
  c.Save(path);
  EXPECT_EQ(Calibration::Load(path).model, c.model);
  const Calibration t = Calibration::FromJson(c.ToJson(), "text");
  EXPECT_EQ(t.model, c.model);
  EXPECT_EQ(t.isotonic.y, c.isotonic.y);
  ExpectContains(ErrorOf([&] { Calibration::FromJson("{", "carried by rim.pt"); }),
                 "calibration carried by rim.pt: malformed JSON");
}

TEST(Metrics, ExpectedCalibrationErrorAndBrierByHand) {
  // Two bins of two: |0.15 - 0| / 2 + |0.35 - 1| / 2 = 0.4.
  EXPECT_NEAR(ExpectedCalibrationError({0.1, 0.2, 0.3, 0.4}, {0, 0, 1, 1}, 2), 0.4, 1e-12);
  // (0.01 + 0.04 + 0.49 + 0.36) / 4.
  EXPECT_NEAR(BrierScore({0.1, 0.2, 0.3, 0.4}, {0, 0, 1, 1}), 0.225, 1e-12);
  // Unequal bins of 5 in 2: [0, 2) and [2, 5) of the ascending order .1 .3 | .5 .7 .9 with
  // labels 0 1 | 0 1 1: 2/5 |0.2 - 0.5| + 3/5 |0.7 - 2/3| = 0.12 + 0.02.
  EXPECT_NEAR(ExpectedCalibrationError({0.9, 0.1, 0.5, 0.7, 0.3}, {1, 0, 0, 1, 1}, 2), 0.14, 1e-12);
  // The same bins as the reliability diagram's points.
  const std::vector<ReliabilityBin> bins =
      ReliabilityBins({0.9, 0.1, 0.5, 0.7, 0.3}, {1, 0, 0, 1, 1}, 2);
  ASSERT_EQ(bins.size(), 2u);
  EXPECT_EQ(bins[0].count, 2);
  EXPECT_NEAR(bins[0].mean_probability, 0.2, 1e-12);
  EXPECT_NEAR(bins[0].fraction_correct, 0.5, 1e-12);
  EXPECT_EQ(bins[1].count, 3);
  EXPECT_NEAR(bins[1].mean_probability, 0.7, 1e-12);
  EXPECT_NEAR(bins[1].fraction_correct, 2.0 / 3, 1e-12);
  EXPECT_EQ(ReliabilityBins({0.5, 0.5}, {0, 1}, 10).size(), 2u);  // empty bins left out
  // 10 equal-mass bins of 20 queries (2 each); a perfectly calibrated pair per bin gives 0.
  std::vector<double> p;
  std::vector<int> y;
  for (int b = 0; b < 10; ++b) {
    p.insert(p.end(), {0.5, 0.5});
    y.insert(y.end(), {0, 1});
  }
  EXPECT_NEAR(ExpectedCalibrationError(p, y), 0.0, 1e-12);
  EXPECT_NEAR(BrierScore(p, y), 0.25, 1e-12);
}

TEST(Metrics, PrecisionCoverageByHand) {
  // Accepting in order .9 (1), .8 (0), .7 (1), .6 (0): precision 1, 1/2, 2/3, 1/2.
  const PrecisionCoverage pc = ComputePrecisionCoverage({0.7, 0.9, 0.6, 0.8}, {1, 1, 0, 0});
  const std::vector<double> precision = {1, 0.5, 2.0 / 3, 0.5};
  ASSERT_EQ(pc.precision.size(), 4u);
  for (size_t i = 0; i < 4; ++i) {
    EXPECT_NEAR(pc.precision[i], precision[i], 1e-12) << i;
    EXPECT_NEAR(pc.coverage[i], (i + 1) / 4.0, 1e-12) << i;
  }
  EXPECT_NEAR(pc.auc, (1 + 0.5 + 2.0 / 3 + 0.5) / 4, 1e-12);
  EXPECT_NEAR(pc.at_25, 1.0, 1e-12);
  EXPECT_NEAR(pc.at_50, 0.5, 1e-12);
  EXPECT_NEAR(pc.base_rate, 0.5, 1e-12);
  EXPECT_NEAR(pc.PrecisionAt(0.6), 2.0 / 3, 1e-12);  // ceil(2.4) = 3 accepted
  // Ties are one group whatever the input order: {1 (1), 1 (0)} then 0 (1).
  for (const auto& [s, y] : std::vector<std::pair<std::vector<double>, std::vector<int>>>{
           {{1, 1, 0}, {1, 0, 1}}, {{1, 1, 0}, {0, 1, 1}}}) {
    const PrecisionCoverage t = ComputePrecisionCoverage(s, y);
    EXPECT_NEAR(t.precision[0], 0.5, 1e-12);
    EXPECT_NEAR(t.precision[1], 0.5, 1e-12);
    EXPECT_NEAR(t.precision[2], 2.0 / 3, 1e-12);
  }
  // A perfect ranking of 2 right in 4: precision 1, 1, 2/3, 1/2.
  const ScoreEvaluation e = EvaluateScore("perfect", {4, 3, 2, 1}, {1, 1, 0, 0}, false);
  EXPECT_NEAR(e.curve.auc, (1 + 1 + 2.0 / 3 + 0.5) / 4, 1e-12);
  EXPECT_TRUE(std::isnan(e.ece));
}

// A hand-made result: two views, the Top-1 (view 1) 30 m from the PnP position.
TEST(Features, FromAQueryResult) {
  std::vector<ViewRow> views(2);
  views[0].ecef_from_cam.translation = Eigen::Vector3d(100, 0, 0);
  views[1].ecef_from_cam.translation = Eigen::Vector3d(0, 30, 0);
  QueryResult r;
  r.id = "q";
  r.ok = true;
  r.ecef_from_cam.translation = Eigen::Vector3d(0, 0, 0);
  Candidate a, b;
  a.view = 0;
  a.score = 0.8f;
  a.verified = true;
  a.inliers = 20;
  b.view = 1;
  b.score = 0.7f;
  b.verified = true;
  b.inliers = 60;
  r.retrieved = {a, b};
  r.reranked = {b, a};
  r.verified_inliers = 60;
  r.correspondences = 50;
  r.pnp_inliers = 40;
  r.reprojection_rmse_px = 2;
  r.reprojection_median_px = 1;
  r.inlier_bbox_fraction = 0.25;
  const ConfidenceFeatures f = ExtractConfidenceFeatures(r, views);
  ASSERT_TRUE(f.posed);
  ASSERT_EQ(f.values.size(), ConfidenceFeatureNames().size());
  const std::vector<double> expected = {std::log1p(40.0), 0.8,  std::log1p(60.0), std::log1p(40.0),
                                        21.0 / 61,        0.7f, 0.7f - 0.8f,      std::log1p(2.0),
                                        std::log1p(1.0),  0.25, std::log1p(30.0)};
  for (size_t i = 0; i < expected.size(); ++i)
    EXPECT_NEAR(f.values[i], expected[i], 1e-6) << ConfidenceFeatureNames()[i];
  EXPECT_EQ(RawInlierScore(r), 40);
  EXPECT_NEAR(RawInlierRatioScore(r), 0.8, 1e-12);

  r.ground_truth = Rigid3d(Eigen::Quaterniond::Identity(), Eigen::Vector3d(3, 0, 0));
  EXPECT_TRUE(WithinTarget(r, 5, 5));
  EXPECT_FALSE(WithinTarget(r, 2, 5));
  r.ground_truth->rotation =
      Eigen::Quaterniond(Eigen::AngleAxisd(6 * M_PI / 180, Eigen::Vector3d::UnitZ()));
  EXPECT_FALSE(WithinTarget(r, 5, 5));
  EXPECT_TRUE(WithinTarget(r, 5, 7));

  // The evaluation of a run: the no-pose query is wrong and scores 0 on every row.
  QueryResult failed = r;
  failed.ok = false;
  const ConfidenceEvaluation ev = EvaluateConfidence({r, failed}, views, nullptr, 5, 5);
  EXPECT_EQ(ev.correct, (std::vector<int>{0, 0}));  // r is 6 deg off
  ASSERT_EQ(ev.rows.size(), 2u);
  EXPECT_EQ(ev.rows[0].name, "pnp_inliers");
  EXPECT_TRUE(ev.reliability.empty());
  const ConfidenceEvaluation ev7 = EvaluateConfidence({r, failed}, views, nullptr, 5, 7);
  EXPECT_EQ(ev7.correct, (std::vector<int>{1, 0}));
  EXPECT_NEAR(ev7.rows[1].curve.auc, 1.0 * 0.5 + 0.5 * 0.5, 1e-12);  // precision 1, then 1/2

  r.ok = false;  // no pose: no features, confidence 0, baselines 0
  EXPECT_FALSE(ExtractConfidenceFeatures(r, views).posed);
  EXPECT_EQ(RawInlierScore(r), 0);
  EXPECT_FALSE(WithinTarget(r, 5, 5));
  r.ok = true;
  r.reranked[0].view = 7;  // not in the database
  ExpectContains(ErrorOf([&] { ExtractConfidenceFeatures(r, views); }), "not in the database");
}

// The command lines (paths do not exist: refused before any data is read).
void ExpectRefused(const std::vector<std::string>& args, const std::string& needle) {
  test::ExpectCommandRefused(&AddLocalizeCommands, args, needle);
}
const std::vector<std::string> kLocalize = {
    "localize",       "--db",  "/nonexistent/db",       "--queries",
    "/nonexistent/q", "--out", "/nonexistent/out.jsonl"};
std::vector<std::string> With(std::vector<std::string> base, const std::vector<std::string>& more) {
  base.insert(base.end(), more.begin(), more.end());
  return base;
}

TEST(ConfidenceCommands, MinConfidenceNeedsACalibrationAndAProbability) {
  ExpectRefused(With(kLocalize, {"--min-confidence", "0.5"}),
                "--min-confidence needs --calibration");
  ExpectRefused(With(kLocalize, {"--target-m", "3"}), "apply with --calibration only");
  const Calibration c = RealFeatureCalibration();
  const std::string path = test::MakeTempDir("confidence-cli") + "/calib.json";
  c.Save(path);
  ExpectRefused(With(kLocalize, {"--calibration", path, "--min-confidence", "1.5"}),
                "--min-confidence must be a probability in [0, 1], got 1.5");
  ExpectRefused(With(kLocalize, {"--calibration", path, "--min-confidence", "-0.1"}),
                "--min-confidence must be a probability in [0, 1]");
}

TEST(ConfidenceCommands, AnotherBackendOrTargetIsRefused) {
  const Calibration c = RealFeatureCalibration();  // fitted for rim at 5 m / 5 deg
  const std::string path = test::MakeTempDir("confidence-cli-mismatch") + "/calib.json";
  c.Save(path);
  ExpectRefused(With(kLocalize, {"--calibration", path}),
                "fitted for backend rim, this run uses sift");
  Calibration sift = c;
  sift.backend = "sift";
  sift.Save(path);
  ExpectRefused(With(kLocalize, {"--calibration", path, "--target-m", "3"}),
                "target error of 5 m / 5 deg, this run asks for 3 m / 5 deg");
  ExpectRefused(With(kLocalize, {"--calibration", "/nonexistent/calib.json"}),
                "/nonexistent/calib.json");
}

// A calibration flight with fewer than 50 queries (--limit counts) or without ground truth is
// refused before any model is loaded or query localized.
TEST(ConfidenceCommands, CalibrateRefusesShortOrUnlabelledFlights) {
  const std::string dir = test::MakeTempDir("confidence-cli-flight");
  auto flight = [&](const std::string& name, int n, bool truth) {
    std::vector<QueryRow> rows;
    for (int i = 0; i < n; ++i) {
      QueryRow q;
      q.id = "q" + std::to_string(i);
      q.image = "images/" + q.id + ".png";
      q.camera = PinholeCamera::FromHorizontalFov(320, 240, 60.0);
      if (truth || i != n / 2) q.ecef_from_cam = Rigid3d();
      rows.push_back(q);
    }
    std::filesystem::create_directories(dir + "/" + name);
    WriteQueriesCsv(dir + "/" + name + "/queries.csv", rows);
    return dir + "/" + name;
  };
  const std::string short_flight = flight("short", 49, true);
  const std::string long_flight = flight("long", 60, true);
  const std::string unlabelled = flight("unlabelled", 60, false);
  const std::vector<std::string> cal = {"calibrate", "--db", "/nonexistent/db", "--out",
                                        dir + "/c.json"};
  ExpectRefused(With(cal, {"--queries", short_flight}),
                "calibration needs at least 50 queries with ground truth, got 49");
  ExpectRefused(With(cal, {"--queries", long_flight, "--limit", "20"}),
                "calibration needs at least 50 queries with ground truth, got 20");
  ExpectRefused(With(cal, {"--queries", unlabelled}), "query q30 has no ground truth");
  // Enough labelled queries get past these checks (to the missing database).
  ExpectRefused(With(cal, {"--queries", long_flight}), "/nonexistent/db");
  EXPECT_FALSE(std::filesystem::exists(dir + "/c.json"));
}

// rim eval refuses a calibration fitted for another backend than the one it is given for, and
// one named for a backend the run does not evaluate.
TEST(ConfidenceCommands, EvalRefusesACalibrationOfAnotherBackend) {
  const Calibration c = RealFeatureCalibration();  // fitted for rim
  const std::string path = test::MakeTempDir("confidence-cli-eval") + "/calib.json";
  c.Save(path);
  const std::vector<std::string> eval = {
      "eval",           "--db",     "/nonexistent/db",    "--queries",
      "/nonexistent/q", "--report", "/nonexistent/report"};
  ExpectRefused(With(eval, {"--calibration", path}),
                "refused: the calibration was fitted for backend rim, this run uses sift");
  ExpectRefused(With(eval, {"--compare", "sift,separate", "--separate-preset", "tiny",
                            "--calibration", "sift=" + path}),
                "fitted for backend rim, this run uses sift");
  ExpectRefused(With(eval, {"--calibration", "rim=" + path}),
                "names backend 'rim', which this run does not evaluate");
}

TEST(ConfidenceCommands, CalibrateRefusesBadTargets) {
  const std::vector<std::string> cal = {"calibrate",          "--db",           "/nonexistent/db",
                                        "--queries",          "/nonexistent/q", "--out",
                                        "/nonexistent/c.json"};
  ExpectRefused(With(cal, {"--target-m", "0"}), "--target-m must be positive");
  ExpectRefused(With(cal, {"--target-deg", "-1"}), "--target-deg must be positive");
  ExpectRefused(With(cal, {"--l2", "-1"}), "--l2 must be >= 0");
}

}  // namespace
}  // namespace rim::localize
