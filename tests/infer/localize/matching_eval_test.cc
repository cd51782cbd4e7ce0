// The matching benchmark (infer/localize/matching_eval.h): the pose AUC against a hand
// computation, the relative pose from exact matches, and the whole benchmark on a rendered pair
// of a synthetic world with SIFT (real matches: high precision, a correct relative pose) against
// the same backend with its matches scrambled (the metrics must see it).
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <filesystem>
#include <random>

#include "data/dbbuild/build.h"
#include "data/db/database.h"
#include "data/db/pairs.h"
#include "data/mesh/world.h"
#include "data/render/renderer.h"
#include "data/render/sampler.h"
#include "infer/eval/plots.h"
#include "infer/localize/matching_eval.h"
#include "tests/test_util.h"

namespace rim::localize {
namespace {

TEST(PoseAuc, MatchesAHandComputation) {
  // Errors 1, 3, 90 deg: recall 1/3 from 1 deg, 2/3 from 3 deg. Up to 5 deg the area is
  // (1 * 1/3) / 2 + 2 * (1/3 + 2/3) / 2 + 2 * 2/3 = 2.5, i.e. AUC 0.5; up to 2 deg:
  // 1/6 + 1 * 1/3 = 0.5 -> 0.25.
  const auto auc = PoseAuc({90, 3, 1}, {2, 5});
  EXPECT_NEAR(auc.at(5), 0.5, 1e-12);
  EXPECT_NEAR(auc.at(2), 0.25, 1e-12);
  EXPECT_NEAR(PoseAuc({0, 0}, {10}).at(10), 1.0, 1e-12);
  EXPECT_NEAR(PoseAuc({90}, {10}).at(10), 0.0, 1e-12);
}

TEST(RelativePose, RecoveredFromExactMatches) {
  const PinholeCamera cam = PinholeCamera::FromHorizontalFov(320, 240, 60);
  const Eigen::Matrix3d r =
      Eigen::AngleAxisd(0.2, Eigen::Vector3d(0.3, 1, 0.1).normalized()).toRotationMatrix();
  const Eigen::Vector3d t(0.8, -0.1, 0.3);  // cam_b_from_cam_a
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> u(-1, 1);
  std::vector<Eigen::Vector2d> a, b;
  for (int i = 0; i < 200; ++i) {
    const Eigen::Vector3d p(2 * u(rng), 1.5 * u(rng), 6 + 2 * u(rng));
    const Eigen::Vector3d q = r * p + t;
    if (q.z() <= 0) continue;
    a.push_back(cam.Project(p));
    b.push_back(cam.Project(q));
  }
  Eigen::Matrix3d re;
  Eigen::Vector3d te;
  ASSERT_TRUE(EstimateRelativePose(a, b, cam, cam, 0.5, &re, &te));
  const auto [er, et] = RelativePoseError(re, te, r, t);
  EXPECT_LT(er, 0.05);
  EXPECT_LT(et, 0.1);
  // A wrong ground truth is seen: the same estimate against a rotated answer.
  const Eigen::Matrix3d off =
      Eigen::AngleAxisd(0.1, Eigen::Vector3d::UnitZ()).toRotationMatrix() * r;
  EXPECT_NEAR(RelativePoseError(re, te, off, t).first, 0.1 * 180 / M_PI, 0.1);
  EXPECT_FALSE(EstimateRelativePose({a.begin(), a.begin() + 4}, {b.begin(), b.begin() + 4}, cam,
                                    cam, 0.5, &re, &te));
}

// A backend whose matches are those of another one with the reference side rotated by half.
class Scrambled : public FeatureBackend {
 public:
  explicit Scrambled(std::unique_ptr<FeatureBackend> b) : b_(std::move(b)) {}
  retrieval::IndexIdentity Identity() const override { return b_->Identity(); }
  ImageFeatures Extract(const at::Tensor& rgb) override { return b_->Extract(rgb); }
  MatchPairs Match(const ImageFeatures& q, const retrieval::ViewFeatures& r) override {
    MatchPairs m = b_->Match(q, r);
    std::vector<int> js;
    for (const auto& p : m) js.push_back(p.second);
    std::rotate(js.begin(), js.begin() + js.size() / 2, js.end());
    for (size_t k = 0; k < m.size(); ++k) m[k].second = js[k];
    return m;
  }

 private:
  std::unique_ptr<FeatureBackend> b_;
};

TEST(MatchingEval, SiftOnARenderedPairAndScrambledMatches) {
  WorldOptions w = WorldPreset("urban");
  w.size_m = 240;
  w.texel_m = 0.5;
  const Mesh mesh = MakeSyntheticWorld(w);
  Renderer renderer(mesh, 2);
  const std::string db = test::MakeTempDir("matching-eval") + "/db";
  GridOptions g;
  g.x_min = -20;
  g.x_max = 20;
  g.y_min = g.y_max = 0;
  g.spacing_m = 40;
  g.altitudes_m = {560};
  g.pitches_deg = {-90};
  g.yaws_deg = {0};
  BuildOptions b;
  b.camera = PinholeCamera::FromHorizontalFov(320, 240, 60.0);
  b.image_format = "png";
  b.progress = false;
  BuildDatabase(renderer, GridViews(mesh.area, g), db, b);
  const std::vector<PairView> views = DatabasePairViews(db);
  ASSERT_EQ(views.size(), 2u);
  const std::vector<PairRow> rows = MakePairRows(views, views, {ViewPair{0, 1}});

  BackendOptions o;
  o.kind = LocalMethod::kSift;
  o.num_keypoints = 1000;
  MatchingEvalOptions e;
  e.progress = false;
  PairMatches example;
  auto sift = MakeBackend(o);
  const MatchingMetrics m = EvaluateMatching(*sift, "sift", rows, e, &example);
  EXPECT_EQ(m.pairs, 1);
  EXPECT_GT(m.matches, 50);
  EXPECT_GT(m.precision.at(3), 0.8);
  EXPECT_GE(m.precision.at(5), m.precision.at(3));
  EXPECT_GE(m.precision.at(3), m.precision.at(1));
  EXPECT_GT(m.repeatability.at(3), 0.3);
  EXPECT_GT(m.inliers, 0.5 * m.matches);
  ASSERT_EQ(m.pose_errors_deg.size(), 1u);
  EXPECT_LT(m.pose_errors_deg[0], 10);
  EXPECT_EQ(example.kp_a.size(), size_t(m.matches));

  Scrambled bad(MakeBackend(o));
  const MatchingMetrics s = EvaluateMatching(bad, "scrambled", rows, e);
  EXPECT_EQ(s.matches, m.matches);
  EXPECT_LT(s.precision.at(3), 0.1);
  // (Fundamental inliers at 8 px are no test of wrong matches: a 1-D constraint that loose fits
  // most random matches in a 320 x 240 image. The relative pose is.)
  ASSERT_EQ(s.pose_errors_deg.size(), 1u);
  EXPECT_GT(s.pose_errors_deg[0], 10);
  EXPECT_DOUBLE_EQ(s.repeatability.at(3), m.repeatability.at(3));  // same keypoints

  const std::string report = test::MakeTempDir("matching-eval-report");
  WriteMatchingReport({m, s}, {example, {}}, e, report);
  EXPECT_TRUE(std::filesystem::exists(report + "/report.json"));
  EXPECT_TRUE(std::filesystem::exists(report + "/figures/precision.gp"));
  if (eval::GnuplotAvailable()) {
    EXPECT_TRUE(std::filesystem::exists(report + "/precision.png"));
  }
  EXPECT_TRUE(std::filesystem::exists(report + "/matches_sift.png"));
}

}  // namespace
}  // namespace rim::localize
