// Grid sampler, polygons, shards and pose-near positives.
#include <gtest/gtest.h>

#include <cmath>
#include <set>

#include "data/core/check.h"
#include "data/render/sampler.h"

namespace rim {
namespace {

const EnuFrame kArea(Geodetic{46.52, 6.57, 400.0});

TEST(Grid, CartesianProductOfThePaperPresets) {
  GridOptions g = GridOptions::Urbanscape();
  g.x_min = -40;
  g.x_max = 40;  // 5 positions
  g.y_min = 0;
  g.y_max = 20;  // 2 positions
  const std::vector<ViewSpec> views = GridViews(kArea, g);
  ASSERT_EQ(views.size(), 5u * 2 * 5 * 1 * 4);
  std::set<std::string> ids;
  for (const auto& v : views) ids.insert(v.id);
  EXPECT_EQ(ids.size(), views.size());
  // First view: south-west corner, 500 m, pitch -75, yaw 0; its ENU position is the grid point.
  const ViewSpec& v0 = views[0];
  EXPECT_EQ(v0.id, "g0000_0000_a0_p0_y0");
  EXPECT_DOUBLE_EQ(v0.position.h_m, 500);
  EXPECT_DOUBLE_EQ(v0.attitude.pitch_deg, -75);
  const Eigen::Vector3d enu = kArea.EcefToEnu(v0.ecef_from_cam.translation);
  // Heights are along the ellipsoid normal at the grid point, which tilts by 40 m / 6378 km from
  // the area's up: 0.6 mm of horizontal offset at 100 m above the origin.
  EXPECT_NEAR(enu.x(), -40, 1e-3);
  EXPECT_NEAR(enu.y(), 0, 1e-3);
  EXPECT_NEAR(enu.z(), 100, 0.01);
  EXPECT_NEAR(kArea.EcefToEnu(views[4].ecef_from_cam.translation).z(), 175,
              0.01);  // altitude 575 m
  // Neighbouring grid points are 20 m apart.
  const Eigen::Vector3d e1 = kArea.EcefToEnu(views[20].ecef_from_cam.translation);
  EXPECT_NEAR(e1.x() - enu.x(), 20, 1e-3);
  EXPECT_EQ(views[20].ix, 1);
  for (size_t i = 0; i < views.size(); ++i) EXPECT_EQ(views[i].index, static_cast<int64_t>(i));

  GridOptions park = GridOptions::Park();
  park.x_min = park.x_max = park.y_min = park.y_max = 0;
  EXPECT_EQ(GridViews(kArea, park).size(), 3u * 2 * 4);
}

TEST(Grid, PolygonClip) {
  GridOptions g;
  g.x_min = g.y_min = 0;
  g.x_max = g.y_max = 100;
  g.spacing_m = 10;
  g.altitudes_m = {500};
  g.pitches_deg = {-90};
  g.yaws_deg = {0};
  g.polygon = {{0, 0}, {100, 0}, {0, 100}};  // triangle x + y <= 100, boundary included
  const auto views = GridViews(kArea, g);
  EXPECT_EQ(views.size(), 66u);  // sum_{i=0..10} (11 - i)
  EXPECT_TRUE(PointInPolygon({50, 50}, g.polygon));
  EXPECT_FALSE(PointInPolygon({60, 50}, g.polygon));
}

TEST(Shard, DisjointSlicesCoverAll) {
  GridOptions g;
  const auto views = GridViews(kArea, g);
  std::set<std::string> all;
  size_t total = 0;
  for (int i = 0; i < 3; ++i) {
    const auto part = SelectShard(views, Shard::Parse(std::to_string(i) + "/3"));
    total += part.size();
    for (const auto& v : part) all.insert(v.id);
  }
  EXPECT_EQ(total, views.size());
  EXPECT_EQ(all.size(), views.size());
  EXPECT_EQ(Shard::Parse("2/5").Suffix(), "shard-2-of-5");
  EXPECT_THROW(Shard::Parse("3/3"), Error);
  EXPECT_THROW(Shard::Parse("1-3"), Error);
  EXPECT_THROW(Shard::Parse("1/3x"), Error);
}

TEST(Positives, BoundedSeededPerturbations) {
  const Rigid3d query = EcefFromCamPose({46.521, 6.571, 520}, {30, -60, 2});
  PositiveOptions o;
  o.count = 50;
  o.seed = 5;
  const auto a = PoseNearViews(query, "q7", 7, o), b = PoseNearViews(query, "q7", 7, o);
  ASSERT_EQ(a.size(), 50u);
  const EnuFrame local(EcefToGeodetic(query.translation));
  double max_h = 0, max_v = 0;
  for (size_t k = 0; k < a.size(); ++k) {
    EXPECT_EQ(a[k].ecef_from_cam.translation, b[k].ecef_from_cam.translation);
    const Eigen::Vector3d d = local.EcefToEnu(a[k].ecef_from_cam.translation);
    max_h = std::max(max_h, d.head<2>().norm());
    max_v = std::max(max_v, std::abs(d.z()));
    const double angle = RotationAngle(query.rotation, a[k].ecef_from_cam.rotation) * 180 / M_PI;
    EXPECT_LE(angle, o.max_yaw_deg + o.max_pitch_deg + o.max_roll_deg + 1e-3);
    EXPECT_LE(std::abs(a[k].attitude.pitch_deg + 60), o.max_pitch_deg + 1e-9);
  }
  EXPECT_LE(max_h, o.max_horizontal_m + 1e-6);
  EXPECT_LE(max_v, o.max_vertical_m + 1e-6);
  EXPECT_GT(max_h, 0.5 * o.max_horizontal_m);  // the bounds are used, not just respected
  EXPECT_EQ(a[3].id, "q7_pos3");
  o.seed = 6;
  EXPECT_NE(PoseNearViews(query, "q7", 7, o)[0].ecef_from_cam.translation,
            a[0].ecef_from_cam.translation);
}

}  // namespace
}  // namespace rim
