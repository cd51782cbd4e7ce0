// Geometric verification on analytic scenes: a known camera sees random 3D points (ECEF near a
// real area origin, so absolute coordinates are millions of metres); outliers are injected.
#include "infer/verify/verify.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <random>

#include "data/core/check.h"
#include "data/geo/attitude.h"
#include "data/geo/geodesy.h"

namespace rim::verify {
namespace {

struct Scene {
  PinholeCamera camera = PinholeCamera::FromHorizontalFov(640, 480, 60.0);
  EnuFrame area{Geodetic{46.52, 6.56, 400.0}};
  Rigid3d ecef_from_cam;
  std::vector<Eigen::Vector3d> points_in_area;  // X_ecef - origin
  std::vector<Eigen::Vector2d> uv;
};

// Camera 550 m above the area looking down at 70 degrees; points on rough ground below it.
Scene MakeScene(int n, uint64_t seed) {
  Scene s;
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<double> u(0, 1);
  s.ecef_from_cam = EcefFromCamPose(s.area.EnuToGeodetic({20, -30, 550}), YawPitchRoll{35, -70, 2});
  const Rigid3d cam_from_ecef = s.ecef_from_cam.Inverse();
  while (static_cast<int>(s.uv.size()) < n) {
    const Eigen::Vector2d uv(u(rng) * s.camera.width, u(rng) * s.camera.height);
    const double depth = 450 + 250 * u(rng);
    const Eigen::Vector3d p_cam = s.camera.Unproject(uv) * depth;
    const Eigen::Vector3d x_ecef = s.ecef_from_cam * p_cam;
    EXPECT_LT((cam_from_ecef * x_ecef - p_cam).norm(), 1e-6);
    s.uv.push_back(uv);
    s.points_in_area.push_back(x_ecef - s.area.origin_ecef());
  }
  return s;
}

TEST(Pnp, RecoversKnownPoseWithOutliers) {
  Scene s = MakeScene(300, 1);
  std::mt19937_64 rng(2);
  std::normal_distribution<double> noise(0, 0.5);
  std::uniform_real_distribution<double> u(0, 1);
  std::vector<bool> outlier(s.uv.size(), false);
  for (size_t i = 0; i < s.uv.size(); ++i) {
    s.uv[i] += Eigen::Vector2d(noise(rng), noise(rng));
    if (i % 3 == 0) {  // a third are wrong pairings: random pixels
      s.uv[i] = Eigen::Vector2d(u(rng) * 640, u(rng) * 480);
      outlier[i] = true;
    }
  }
  const PnpResult r = SolvePnp(s.uv, s.points_in_area, s.camera, s.area.origin_ecef());
  ASSERT_TRUE(r.ok) << r.reason;
  const Rigid3d ecef_from_cam = r.cam_from_world.Inverse();
  EXPECT_LT((ecef_from_cam.translation - s.ecef_from_cam.translation).norm(), 1.0);
  EXPECT_LT(RotationAngle(ecef_from_cam.rotation, s.ecef_from_cam.rotation) * 180 / M_PI, 0.1);
  EXPECT_LT(r.rmse_px, 1.0);
  EXPECT_GE(r.inliers, 190);
  int wrong_inliers = 0;
  for (int i : r.inlier_indices) wrong_inliers += outlier[i];
  EXPECT_LE(wrong_inliers, 3);  // a random pixel may fall within 8 px of its true projection
  // cam_from_area and cam_from_world describe the same camera.
  const Eigen::Vector3d x = s.points_in_area[1];
  EXPECT_LT((r.cam_from_area * x - r.cam_from_world * (x + s.area.origin_ecef())).norm(), 1e-6);
}

TEST(Pnp, ExactDataGivesMillimetrePose) {
  Scene s = MakeScene(50, 3);
  const PnpResult r = SolvePnp(s.uv, s.points_in_area, s.camera, s.area.origin_ecef());
  ASSERT_TRUE(r.ok) << r.reason;
  EXPECT_EQ(r.inliers, 50);
  EXPECT_LT((r.cam_from_world.Inverse().translation - s.ecef_from_cam.translation).norm(), 1e-3);
  EXPECT_LT(r.rmse_px, 1e-4);
}

TEST(Pnp, FailuresAreExplicit) {
  Scene s = MakeScene(5, 4);
  PnpResult r = SolvePnp(s.uv, s.points_in_area, s.camera, s.area.origin_ecef());
  EXPECT_FALSE(r.ok);
  EXPECT_NE(r.reason.find("too few"), std::string::npos) << r.reason;
  // Pure noise: no consistent pose with enough inliers.
  Scene t = MakeScene(40, 5);
  std::mt19937_64 rng(6);
  std::shuffle(t.uv.begin(), t.uv.end(), rng);
  PnpOptions o;
  o.min_inliers = 20;
  o.max_iters = 500;
  r = SolvePnp(t.uv, t.points_in_area, t.camera, t.area.origin_ecef(), o);
  EXPECT_FALSE(r.ok);
  EXPECT_FALSE(r.reason.empty());
  std::vector<Eigen::Vector3d> bad = t.points_in_area;
  bad[0].x() = std::nan("");
  EXPECT_FALSE(SolvePnp(t.uv, bad, t.camera, t.area.origin_ecef()).ok);
  o.reprojection_px = -1;
  EXPECT_THROW(SolvePnp(t.uv, t.points_in_area, t.camera, t.area.origin_ecef(), o), rim::Error);
}

TEST(Fundamental, SeparatesInliersFromOutliers) {
  // Two cameras 60 m apart see the same points; 30 % of the matches are random.
  Scene a = MakeScene(200, 7);
  const Rigid3d ecef_from_b =
      EcefFromCamPose(a.area.EnuToGeodetic({80, -10, 560}), YawPitchRoll{20, -65, 0});
  const Rigid3d b_from_ecef = ecef_from_b.Inverse();
  std::vector<Eigen::Vector2d> pa, pb;
  std::vector<int> truth;
  std::mt19937_64 rng(8);
  std::uniform_real_distribution<double> u(0, 1);
  std::normal_distribution<double> noise(0, 0.5);
  for (size_t i = 0; i < a.uv.size(); ++i) {
    const Eigen::Vector3d p_b = b_from_ecef * (a.points_in_area[i] + a.area.origin_ecef());
    if (p_b.z() <= 0) continue;
    const bool out = u(rng) < 0.3;
    pa.push_back(a.uv[i]);
    pb.push_back(
        out ? Eigen::Vector2d(u(rng) * 640, u(rng) * 480)
            : Eigen::Vector2d(a.camera.Project(p_b) + Eigen::Vector2d(noise(rng), noise(rng))));
    truth.push_back(!out);
  }
  const FundamentalResult r = VerifyFundamental(pa, pb);
  ASSERT_TRUE(r.ok) << r.reason;
  int tp = 0, fp = 0, good = 0;
  for (size_t i = 0; i < truth.size(); ++i) {
    good += truth[i];
    tp += truth[i] && r.inlier_mask[i];
    fp += !truth[i] && r.inlier_mask[i];
  }
  EXPECT_GE(tp, good * 0.95);
  // An 8 px band around an epipolar line catches some random points; far fewer than the inliers.
  EXPECT_LT(fp, 0.25 * (truth.size() - good));
  EXPECT_EQ(r.inliers, tp + fp);
  // Epipolar constraint of a true match.
  for (size_t i = 0; i < truth.size(); ++i) {
    if (!truth[i]) continue;
    const Eigen::Vector3d xa(pa[i].x(), pa[i].y(), 1), xb(pb[i].x(), pb[i].y(), 1);
    const Eigen::Vector3d line = r.F * xa;
    EXPECT_LT(std::abs(xb.dot(line)) / line.head<2>().norm(), 8.0);
    break;
  }
}

TEST(Fundamental, FewOrBadMatchesAreGraceful) {
  std::vector<Eigen::Vector2d> a(7, Eigen::Vector2d(1, 2)), b(7, Eigen::Vector2d(3, 4));
  FundamentalResult r = VerifyFundamental(a, b);
  EXPECT_FALSE(r.ok);
  EXPECT_EQ(r.inliers, 0);
  EXPECT_EQ(r.inlier_mask.size(), 7u);
  EXPECT_NE(r.reason.find("too few"), std::string::npos);
  a.resize(20, Eigen::Vector2d(5, 5));
  b.resize(20, Eigen::Vector2d(5, 5));           // all coincident: degenerate
  EXPECT_NO_THROW(r = VerifyFundamental(a, b));  // reported in the result, never thrown
  EXPECT_FALSE(r.ok) << "a fundamental matrix from coincident points";
  EXPECT_FALSE(r.reason.empty());
  a.pop_back();
  EXPECT_THROW(VerifyFundamental(a, b), rim::Error);
}

}  // namespace
}  // namespace rim::verify
