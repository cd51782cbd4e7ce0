// Ground-truth correspondences on analytic scenes: a plane seen by two known cameras maps by the
// plane homography (at full and resampled resolution, also through the .rcm quantisation); points
// hidden in B by a nearer surface are rejected; the pair sampler keeps the pairs inside its
// bounds; the pairs file round-trips.
#include <gtest/gtest.h>

#include <Eigen/Dense>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <limits>
#include <set>

#include "data/core/check.h"
#include "data/db/correspondence.h"
#include "data/db/database.h"
#include "data/db/pairs.h"
#include "tests/test_util.h"

namespace rim {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

// World frame: z up (an arbitrary Cartesian "ECEF" for the test). OpenCV camera looking at
// `target` from `centre`, image y pointing to world -y as far as possible.
Rigid3d LookAt(const Eigen::Vector3d& centre, const Eigen::Vector3d& target) {
  const Eigen::Vector3d z = (target - centre).normalized();
  const Eigen::Vector3d x = Eigen::Vector3d(0, -1, 0).cross(z).normalized();
  const Eigen::Vector3d y = z.cross(x);
  Eigen::Matrix3d r;
  r << x, y, z;
  return Rigid3d(r, centre);
}

// Ground z = 0, optionally a floating square |x|, |y| <= half at height h (the occluder).
struct Scene {
  double occluder_half = 0, occluder_height = 0;
  // z-depth along the camera ray through (u, v) (z = 1 ray), NaN when nothing is hit.
  double Depth(const PinholeCamera& cam, const Rigid3d& world_from_cam, double u, double v) const {
    const Eigen::Vector3d dir = world_from_cam.rotation * cam.Unproject({u, v});
    const Eigen::Vector3d c = world_from_cam.translation;
    double best = kNaN;
    if (dir.z() < 0) best = -c.z() / dir.z();
    if (occluder_half > 0 && dir.z() != 0) {
      const double t = (occluder_height - c.z()) / dir.z();
      const Eigen::Vector3d p = c + t * dir;
      if (t > 0 && std::abs(p.x()) <= occluder_half && std::abs(p.y()) <= occluder_half &&
          !(t >= best))
        best = t;
    }
    return best;
  }
  ViewGeometry Render(const PinholeCamera& cam, const Rigid3d& pose) const {
    ViewGeometry g;
    g.camera = cam;
    g.ecef_from_cam = pose;
    for (int r = 0; r < cam.height; ++r)
      for (int c = 0; c < cam.width; ++c)
        g.depth.push_back(static_cast<float>(Depth(cam, pose, c + 0.5, r + 0.5)));
    return g;
  }
};

// Homography of the plane z = 0 from image A to image B: H_x = K [r1 r2 t] of cam_from_world.
Eigen::Matrix3d PlaneHomography(const PinholeCamera& cam, const Rigid3d& world_from_cam) {
  const Rigid3d cam_from_world = world_from_cam.Inverse();
  const Eigen::Matrix3d r = cam_from_world.RotationMatrix();
  Eigen::Matrix3d m;
  m << r.col(0), r.col(1), cam_from_world.translation;
  return cam.K() * m;
}

Eigen::Vector2d Apply(const Eigen::Matrix3d& h, const Eigen::Vector2d& x) {
  const Eigen::Vector3d y = h * x.homogeneous();
  return y.hnormalized();
}

const PinholeCamera kCam = PinholeCamera::FromFocal(160, 120, 110.0);
const Rigid3d kPoseA = LookAt({0, 0, 100}, {0, 0, 0});
const Rigid3d kPoseB = LookAt({35, -20, 90}, {5, 5, 0});

TEST(Correspondences, PlaneMatchesAreTheHomography) {
  const Scene plane;
  const ViewGeometry a = plane.Render(kCam, kPoseA), b = plane.Render(kCam, kPoseB);
  const Eigen::Matrix3d h = PlaneHomography(kCam, kPoseB) * PlaneHomography(kCam, kPoseA).inverse();
  const Correspondences c = ComputeCorrespondences(a, b);
  EXPECT_EQ(c.sampled_valid, 160 * 120);
  // Every pixel of A whose homography image is (safely) inside B is matched, and none outside.
  int64_t inside = 0, outside_matched = 0;
  for (int r = 0; r < 120; ++r) {
    for (int col = 0; col < 160; ++col) {
      const Eigen::Vector2d x = Apply(h, {col + 0.5, r + 0.5});
      inside += x.x() > 0.01 && x.y() > 0.01 && x.x() < 159.99 && x.y() < 119.99;
      outside_matched += !(x.x() > -0.01 && x.y() > -0.01 && x.x() < 160.01 && x.y() < 120.01);
    }
  }
  EXPECT_GE(static_cast<int64_t>(c.size()), inside);
  EXPECT_LE(static_cast<int64_t>(c.size()), 160 * 120 - outside_matched);
  EXPECT_GT(inside, 5000);
  double worst = 0;
  for (size_t k = 0; k < c.size(); ++k) {
    worst = std::max(worst, (Apply(h, c.uv_a[k].cast<double>()) - c.uv_b[k].cast<double>()).norm());
  }
  EXPECT_LT(worst, 1e-3) << "correspondences deviate from the plane homography";
  EXPECT_NEAR(c.overlap(), static_cast<double>(c.size()) / (160 * 120), 1e-12);
  EXPECT_DOUBLE_EQ(OverlapFraction(a, b), c.overlap());

  // Sub-pixel warps agree with the homography too.
  std::vector<Eigen::Vector2d> pts = {{40.25, 30.75}, {80.0, 60.0}, {120.6, 90.1}}, warped;
  const auto visible = WarpPoints(a, b, pts, &warped);
  for (size_t k = 0; k < pts.size(); ++k) {
    ASSERT_TRUE(visible[k]);
    EXPECT_LT((warped[k] - Apply(h, pts[k])).norm(), 1e-3);
  }
}

TEST(Correspondences, ThroughQuantisedCoordinateMapsAndResampling) {
  const Scene plane;
  const ViewGeometry a = plane.Render(kCam, kPoseA), b = plane.Render(kCam, kPoseB);
  const Eigen::Vector3d origin(1000, -2000, 30);
  const CoordinateMap ma = CoordinateMap::FromDepth(kCam, kPoseA, origin, a.depth);
  const CoordinateMap mb = CoordinateMap::FromDepth(kCam, kPoseB, origin, b.depth);
  // Full resolution through the 1 mm quantisation.
  {
    const ViewGeometry qa = ViewGeometry::FromCoordinateMap(ma),
                       qb = ViewGeometry::FromCoordinateMap(mb);
    const Eigen::Matrix3d h =
        PlaneHomography(kCam, kPoseB) * PlaneHomography(kCam, kPoseA).inverse();
    const Correspondences c = ComputeCorrespondences(qa, qb);
    ASSERT_GT(c.size(), 5000u);
    double worst = 0;
    for (size_t k = 0; k < c.size(); ++k)
      worst =
          std::max(worst, (Apply(h, c.uv_a[k].cast<double>()) - c.uv_b[k].cast<double>()).norm());
    EXPECT_LT(worst, 0.01);
  }
  // Resampled to a network size (other aspect): the homography of the scaled cameras.
  {
    const int w = 112, h = 84;
    const ViewGeometry ra = ViewGeometry::FromCoordinateMap(ma, w, h),
                       rb = ViewGeometry::FromCoordinateMap(mb, w, h);
    EXPECT_EQ(ra.width(), w);
    EXPECT_EQ(ra.height(), h);
    const PinholeCamera small = kCam.Scaled(w, h);
    const Eigen::Matrix3d hom =
        PlaneHomography(small, kPoseB) * PlaneHomography(small, kPoseA).inverse();
    const Correspondences c = ComputeCorrespondences(ra, rb);
    ASSERT_GT(c.size(), 2000u);
    double worst = 0;
    for (size_t k = 0; k < c.size(); ++k)
      worst =
          std::max(worst, (Apply(hom, c.uv_a[k].cast<double>()) - c.uv_b[k].cast<double>()).norm());
    EXPECT_LT(worst, 0.01);
    // Resampled depth equals the analytic depth of the scaled camera (inverse depth is affine).
    for (int r = 0; r < h; r += 7)
      for (int col = 0; col < w; col += 7)
        EXPECT_NEAR(ra.Depth(col, r), plane.Depth(small, kPoseA, col + 0.5, r + 0.5), 2e-3);
  }
}

TEST(Correspondences, OccludedPointsAreRejected) {
  Scene scene;
  scene.occluder_half = 12;
  scene.occluder_height = 25;
  const ViewGeometry a = scene.Render(kCam, kPoseA), b = scene.Render(kCam, kPoseB);
  const Correspondences c = ComputeCorrespondences(a, b);
  std::set<std::pair<int, int>> matched;
  for (size_t k = 0; k < c.size(); ++k)
    matched.insert({static_cast<int>(c.uv_a[k].x()), static_cast<int>(c.uv_a[k].y())});
  const Rigid3d b_from_world = kPoseB.Inverse();
  int64_t occluded = 0, visible = 0, occluded_checked = 0, visible_checked = 0;
  for (int r = 0; r < 120; ++r) {
    for (int col = 0; col < 160; ++col) {
      const double d = a.Depth(col, r);
      ASSERT_TRUE(std::isfinite(d));
      const Eigen::Vector3d x = kPoseA * (d * kCam.PixelRay(col, r));
      const Eigen::Vector3d p = b_from_world * x;
      const Eigen::Vector2d uv = kCam.Project(p);
      if (!(uv.x() >= 0 && uv.y() >= 0 && uv.x() <= 160 && uv.y() <= 120)) continue;
      const bool hidden = scene.Depth(kCam, kPoseB, uv.x(), uv.y()) < p.z() - 0.05;
      occluded += hidden;
      visible += !hidden;
      if (!(uv.x() > 2 && uv.y() > 2 && uv.x() < 158 && uv.y() < 118)) continue;
      // The truth, decided away from depth edges: B's own surface at and around uv.
      int same = 0, nearer = 0;
      for (const Eigen::Vector2d& off :
           {Eigen::Vector2d(0, 0), Eigen::Vector2d(1.5, 1.5), Eigen::Vector2d(-1.5, 1.5),
            Eigen::Vector2d(1.5, -1.5), Eigen::Vector2d(-1.5, -1.5)}) {
        const Eigen::Vector2d q = uv + off;
        const double db = scene.Depth(kCam, kPoseB, q.x(), q.y());
        // Depth of the A-surface point seen at q would be p.z() + O(offset); compare loosely.
        if (std::abs(db - p.z()) < 0.03 * p.z()) ++same;
        if (db < p.z() - 0.1 * p.z()) ++nearer;
      }
      const bool is_matched = matched.count({col, r}) > 0;
      if (nearer == 5) {  // hidden behind the occluder, well inside its silhouette in B
        ++occluded_checked;
        EXPECT_FALSE(is_matched) << "occluded point of A pixel (" << col << ", " << r
                                 << ") accepted";
      }
      if (same == 5 && !hidden) {
        ++visible_checked;
        EXPECT_TRUE(is_matched) << "visible point of A pixel (" << col << ", " << r << ") rejected";
      }
    }
  }
  EXPECT_GT(occluded_checked, 200) << "the scene should hide part of A's ground from B";
  EXPECT_GT(visible_checked, 5000);
  // Overlap counts only the visible part.
  EXPECT_NEAR(c.overlap(), static_cast<double>(visible) / (160 * 120), 0.01);
  EXPECT_GT(occluded, 0);
}

TEST(Correspondences, RejectsBadInput) {
  ViewGeometry g;
  g.camera = kCam;
  g.depth.assign(10, 1.0f);
  EXPECT_THROW(ComputeCorrespondences(g, g), Error);
  CorrespondenceOptions o;
  o.stride = 0;
  const ViewGeometry a = Scene{}.Render(kCam, kPoseA);
  EXPECT_THROW(ComputeCorrespondences(a, a, o), Error);
}

// A database of analytic views written to disk, for the sampler and the pairs file.
std::string WriteAnalyticDb(const std::vector<Rigid3d>& poses) {
  const std::string dir = test::MakeTempDir("pairsdb");
  std::filesystem::create_directories(dir + "/coords");
  std::filesystem::create_directories(dir + "/images");
  const Scene plane;
  const EnuFrame area(Geodetic{46.5, 6.6, 400});  // the maps' origin must agree with area.json
  std::vector<ViewRow> rows;
  for (size_t i = 0; i < poses.size(); ++i) {
    ViewRow v;
    v.index = static_cast<int64_t>(i);
    v.id = "v" + std::to_string(i);
    v.image = "images/" + v.id + ".jpg";
    v.coords = "coords/" + v.id + ".rcm";
    v.ecef_from_cam = poses[i];
    v.camera = kCam;
    CoordinateMap::FromDepth(kCam, poses[i], area.origin_ecef(), plane.Render(kCam, poses[i]).depth)
        .Write(dir + "/" + v.coords);
    std::ofstream(dir + "/" + v.image) << "not read";
    rows.push_back(v);
  }
  WriteViewsCsv(dir + "/views.csv", rows);
  WriteAreaJson(dir + "/area.json", area, "test");
  return dir;
}

TEST(PairSampler, KeepsPairsInsideTheBoundsAndRoundTrips) {
  // v0, v1 overlap strongly; v2 looks elsewhere (no overlap with v0); v3 is v0 rotated 90 deg.
  const Rigid3d v0 = kPoseA, v1 = LookAt({10, 0, 100}, {10, 0, 0}),
                v2 = LookAt({400, 0, 100}, {400, 0, 0});
  const Rigid3d v3(
      kPoseA.rotation * Eigen::Quaterniond(Eigen::AngleAxisd(M_PI / 2, Eigen::Vector3d::UnitZ())),
      kPoseA.translation);
  const std::string dir = WriteAnalyticDb({v0, v1, v2, v3});
  const auto views = DatabasePairViews(dir);
  ASSERT_EQ(views.size(), 4u);
  PairOptions o;
  o.progress = false;
  o.max_angle_deg = 45;
  o.min_overlap = 0.3;
  PairReport rep;
  auto pairs = SamplePairs(views, views, true, o, &rep);
  EXPECT_EQ(rep.candidates, 6);
  // (0,1) only: (0,3)/(1,3) exceed the angle bound; (.,2) are too far (300 m default) / no overlap.
  ASSERT_EQ(pairs.size(), 1u);
  EXPECT_EQ(pairs[0].a, 0u);
  EXPECT_EQ(pairs[0].b, 1u);
  EXPECT_NEAR(pairs[0].distance_m, 10, 1e-9);
  EXPECT_NEAR(pairs[0].angle_deg, 0, 1e-6);
  // Footprint at 100 m with f = 110: 145 m wide; a 10 m shift keeps ~93 % visible.
  EXPECT_NEAR(pairs[0].overlap(), 1 - 10.0 / (160 * 100 / 110.0), 0.03);
  // Wider angle: the rotated copy joins; its 109 x 145 m footprint covers 109 / 145 = 75 % of
  // the 145 x 109 m ones of v0 and v1 (both directions). Then the overlap bounds apply.
  o.max_angle_deg = 100;
  pairs = SamplePairs(views, views, true, o, &rep);
  EXPECT_EQ(pairs.size(), 3u);
  o.max_overlap = 0.8;
  o.min_overlap = 0.5;
  pairs = SamplePairs(views, views, true, o, &rep);
  ASSERT_EQ(pairs.size(), 2u);  // (0,3) and (1,3); (0,1) overlaps 93 %
  EXPECT_EQ(pairs[0].a, 0u);
  EXPECT_EQ(pairs[0].b, 3u);
  EXPECT_EQ(pairs[1].a, 1u);
  EXPECT_NEAR(pairs[0].overlap_ab, 0.75, 0.03);
  EXPECT_NEAR(pairs[1].overlap_ba, 0.75, 0.03);
  EXPECT_NEAR(pairs[0].angle_deg, 90, 1e-6);
  // Caps.
  o.max_overlap = 1;
  o.max_pairs = 1;
  EXPECT_EQ(SamplePairs(views, views, true, o).size(), 1u);
  // File round trip with paths relative to the file.
  const auto rows = MakePairRows(views, views, pairs);
  const std::string path = dir + "/pairs/train.csv";
  WritePairsCsv(path, rows);
  const auto back = ReadPairsCsv(path);
  ASSERT_EQ(back.size(), rows.size());
  for (size_t i = 0; i < rows.size(); ++i) {
    EXPECT_EQ(back[i].id_a, rows[i].id_a);
    EXPECT_EQ(std::filesystem::weakly_canonical(back[i].coords_b),
              std::filesystem::weakly_canonical(rows[i].coords_b));
    EXPECT_DOUBLE_EQ(back[i].overlap, rows[i].overlap);
  }
  o.min_overlap = 0.9;
  o.max_overlap = 0.5;
  EXPECT_THROW(SamplePairs(views, views, true, o), Error);
}

}  // namespace
}  // namespace rim
