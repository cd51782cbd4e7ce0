// The on-disk database: coordinate maps reconstruct every valid point within 1 cm in < 3 bytes per
// pixel, bilinear/nearest lookups, manifests round-trip and reject bad rows, shards merge, a re-run
// resumes, query sets reject NaN poses.
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include "data/core/check.h"
#include "data/core/fs.h"
#include "data/dbbuild/build.h"
#include "data/db/database.h"
#include "data/dbbuild/flight.h"
#include "data/db/queries.h"
#include "data/mesh/world.h"
#include "tests/test_util.h"

namespace rim {
namespace {
namespace fs = std::filesystem;

using test::ErrorOf;

// A small synthetic world (terrain, buildings, trees): realistic depth discontinuities.
const Mesh& World() {
  static const Mesh m = [] {
    WorldOptions o = WorldPreset("urban");
    o.size_m = 240;
    o.texel_m = 0.5;
    return MakeSyntheticWorld(o);
  }();
  return m;
}

TEST(CoordinateMap, ReconstructsWithin1cmInUnder3BytesPerPixel) {
  const Renderer renderer(World(), 2);
  const PinholeCamera cam = PinholeCamera::FromHorizontalFov(180, 120, 60.0);
  double worst = 0, bytes = 0, pixels = 0;
  int64_t checked = 0;
  for (const YawPitchRoll ypr :
       {YawPitchRoll{0, -75, 0}, YawPitchRoll{135, -60, 0}, YawPitchRoll{0, -90, 0}}) {
    const Rigid3d pose = EcefFromCamPose(World().area.EnuToGeodetic({10, -30, 0}), ypr);
    Rigid3d at_height = pose;
    at_height.translation =
        GeodeticToEcef({EcefToGeodetic(pose.translation).lat_deg,
                        EcefToGeodetic(pose.translation).lon_deg, 400.0 + 180.0});
    const RenderedView v = renderer.Render(cam, at_height);
    ASSERT_GT(v.num_valid, 0);
    const CoordinateMap map =
        CoordinateMap::FromDepth(cam, at_height, World().area.origin_ecef(), v.depth);
    const std::string encoded = map.Encode();
    const std::string dir = test::MakeTempDir("cmap");
    map.Write(dir + "/v.rcm");
    const CoordinateMap back = CoordinateMap::Read(dir + "/v.rcm");
    EXPECT_EQ(back.num_valid(), v.num_valid);
    bytes += encoded.size();
    pixels += cam.width * cam.height;
    for (int row = 0; row < cam.height; ++row) {
      for (int col = 0; col < cam.width; ++col) {
        const size_t p = static_cast<size_t>(row) * cam.width + col;
        const auto x = back.PointAtPixel(col, row);
        ASSERT_EQ(x.has_value(), v.valid(col, row));
        if (!x) continue;
        const Eigen::Vector3d rendered(v.xyz[3 * p], v.xyz[3 * p + 1], v.xyz[3 * p + 2]);
        worst = std::max(worst, (*x - rendered).norm());
        ++checked;
      }
    }
  }
  EXPECT_GT(checked, 30000);
  EXPECT_LT(worst, 0.01) << "reconstruction error";
  const double bpp = bytes / pixels;
  EXPECT_LT(bpp, 3.0);
  std::printf(
      "[ measured ] coordinate maps: worst 3D error %.3f mm over %lld points, %.3f bytes/pixel "
      "(paper: 12)\n",
      worst * 1e3, static_cast<long long>(checked), bpp);
}

TEST(CoordinateMap, BilinearWithNearestFallback) {
  // A fronto-parallel plane at depth 10 except one invalid pixel.
  const PinholeCamera cam = PinholeCamera::FromFocal(4, 4, 4.0);
  std::vector<float> depth(16, 10.0f);
  depth[5] = NAN;  // pixel (1, 1)
  const CoordinateMap m = CoordinateMap::FromDepth(cam, Rigid3d(), Eigen::Vector3d::Zero(), depth);
  // Between the centres of pixels (2,2),(3,2),(2,3),(3,3): bilinear = point on the plane.
  const auto p = m.Sample(3.0, 3.0);
  ASSERT_TRUE(p);
  EXPECT_NEAR(p->z(), 10.0, 1e-3);
  EXPECT_NEAR(p->x(), 10.0 * (3.0 - 2.0) / 4.0, 1e-3);
  // Next to the invalid pixel: the nearest valid of the four neighbours.
  // (1.5, 1.3): neighbours (1,0), (2,0), (1,1) invalid, (2,1); the nearest valid centre is (1,0).
  const auto q = m.Sample(1.5, 1.3);
  ASSERT_TRUE(q);
  EXPECT_LT((*q - *m.PointAtPixel(1, 0)).norm(), 1e-12);
  EXPECT_FALSE(m.Sample(-1, 2));
  EXPECT_FALSE(m.PointAtPixel(1, 1));
}

TEST(CoordinateMap, CorruptFilesNameThePath) {
  const std::string dir = test::MakeTempDir("cmap-bad");
  WriteFileAtomic(dir + "/bad.rcm", "RIMCMAP1 truncated");
  const std::string e = ErrorOf([&] { CoordinateMap::Read(dir + "/bad.rcm"); });
  EXPECT_NE(e.find("bad.rcm"), std::string::npos) << e;
}

TEST(Database, BuildResumeShardMerge) {
  const Renderer renderer(World(), 2);
  GridOptions g;
  g.x_min = g.y_min = -40;
  g.x_max = g.y_max = 40;
  g.spacing_m = 40;  // 3 x 3 positions
  g.altitudes_m = {560};
  g.pitches_deg = {-90};
  g.yaws_deg = {0, 180};
  const auto views = GridViews(World().area, g);
  ASSERT_EQ(views.size(), 18u);
  BuildOptions o;
  o.camera = PinholeCamera::FromHorizontalFov(72, 48, 60.0);
  o.progress = false;
  const std::string dir = test::MakeTempDir("db");
  const BuildReport r1 = BuildDatabase(renderer, views, dir, o);
  EXPECT_EQ(r1.rendered, 18);
  EXPECT_EQ(r1.kept, 18);
  // Re-run: everything resumes, nothing is rendered.
  const BuildReport r2 = BuildDatabase(renderer, views, dir, o);
  EXPECT_EQ(r2.rendered, 0);
  EXPECT_EQ(r2.resumed, 18);
  // A removed view (an interrupted run) is re-rendered alone.
  fs::remove(dir + "/coords/" + views[4].id + ".rcm");
  EXPECT_EQ(BuildDatabase(renderer, views, dir, o).rendered, 1);

  const ReferenceDb db = ReferenceDb::Open(dir);
  ASSERT_EQ(db.views().size(), 18u);
  EXPECT_EQ(db.views()[4].id, views[4].id);
  EXPECT_LT((db.views()[4].ecef_from_cam.translation - views[4].ecef_from_cam.translation).norm(),
            1e-6);
  const CoordinateMap m = db.LoadCoordinates(4);
  const auto p = m.PointAtPixel(36, 24);
  ASSERT_TRUE(p);
  // A nadir camera at 560 m over terrain near 400 m (+-10 m) and buildings up to ~65 m.
  const double below =
      (*p + World().area.origin_ecef() - views[4].ecef_from_cam.translation).norm();
  EXPECT_GT(below, 90);
  EXPECT_LT(below, 175);

  // Shards in two folders, merged into a third: same rows as the unsharded build.
  const std::string s0 = test::MakeTempDir("db-s0"), s1 = test::MakeTempDir("db-s1"),
                    merged = test::MakeTempDir("db-m");
  for (int i = 0; i < 2; ++i) {
    BuildOptions so = o;
    const Shard sh = Shard::Parse(std::to_string(i) + "/2");
    so.manifest = "views." + sh.Suffix() + ".csv";
    BuildDatabase(renderer, SelectShard(views, sh), i == 0 ? s0 : s1, so);
  }
  EXPECT_NE(ErrorOf([&] { MergeShards({s0}, merged); }).find("shard 1 of 2 is missing"),
            std::string::npos);
  EXPECT_EQ(MergeShards({s0, s1}, merged), 18);
  const ReferenceDb mdb = ReferenceDb::Open(merged);
  for (size_t i = 0; i < 18; ++i) EXPECT_EQ(mdb.views()[i].id, db.views()[i].id);
  EXPECT_EQ(ReadFileToString(mdb.Path(mdb.views()[7].coords)),
            ReadFileToString(db.Path(db.views()[7].coords)));
}

TEST(Database, DropRuleAndBadRows) {
  const Renderer renderer(World(), 2);
  GridOptions g;
  g.x_min = g.x_max = 0;
  g.y_min = g.y_max = 0;
  g.altitudes_m = {600};
  g.pitches_deg = {-90, 0};  // the horizontal view is mostly sky: dropped
  g.yaws_deg = {0};
  BuildOptions o;
  o.camera = PinholeCamera::FromHorizontalFov(48, 32, 60.0);
  o.progress = false;
  const std::string dir = test::MakeTempDir("db-drop");
  const BuildReport r = BuildDatabase(renderer, GridViews(World().area, g), dir, o);
  EXPECT_EQ(r.kept, 1);
  EXPECT_EQ(r.dropped, 1);
  EXPECT_EQ(BuildDatabase(renderer, GridViews(World().area, g), dir, o).rendered,
            0);  // the drop is remembered
  // A corrupted manifest row: the error names the file, row and id.
  std::string csv = ReadFileToString(dir + "/views.csv");
  const size_t line2 = csv.find('\n') + 1;
  const size_t qw = csv.find(
      ",",
      csv.find(
          ",",
          csv.find(
              ",",
              csv.find(",", csv.find(",", csv.find(",", csv.find(",", line2) + 1) + 1) + 1) + 1) +
              1) +
          1);
  csv.replace(qw + 1, csv.find(',', qw + 1) - qw - 1, "nan");
  WriteFileAtomic(dir + "/views.csv", csv);
  const std::string e = ErrorOf([&] { ReferenceDb::Open(dir); });
  EXPECT_NE(e.find("views.csv' row 2"), std::string::npos) << e;
}

TEST(Queries, RoundTripAndNaNPoseIsAnError) {
  const std::string dir = test::MakeTempDir("queries");
  QueryRow a{"q0", "images/q0.jpg", PinholeCamera::FromFocal(640, 480, 500),
             EcefFromCamPose({46.5, 6.5, 600}, {10, -80, 0})};
  QueryRow b{"q1", "images/q1.jpg", PinholeCamera::FromFocal(640, 480, 500), std::nullopt};
  WriteQueriesCsv(dir + "/queries.csv", {a, b});
  const auto rows = ReadQueriesCsv(dir + "/queries.csv");
  ASSERT_EQ(rows.size(), 2u);
  ASSERT_TRUE(rows[0].ecef_from_cam);
  EXPECT_LT((rows[0].ecef_from_cam->translation - a.ecef_from_cam->translation).norm(), 1e-9);
  EXPECT_FALSE(rows[1].ecef_from_cam);
  std::ofstream(dir + "/bad.csv")
      << "id,image,width,height,fx,fy,cx,cy,x_ecef,y_ecef,z_ecef,qw,qx,qy,qz\n"
      << "q0,a.jpg,640,480,500,500,320,240,1,2,3,1,0,0,0\n"
      << "q1,b.jpg,640,480,500,500,320,240,nan,2,3,1,0,0,0\n";
  const std::string e = ErrorOf([&] { ReadQueriesCsv(dir + "/bad.csv"); });
  EXPECT_NE(e.find("bad.csv' row 3"), std::string::npos) << e;
  EXPECT_NE(e.find("q1"), std::string::npos) << e;
  EXPECT_NE(e.find("x_ecef"), std::string::npos) << e;
}

TEST(Queries, DjiCsvImport) {
  const std::string dir = test::MakeTempDir("dji");
  std::ofstream(dir + "/flight.csv") << "image,lat,lon,alt,yaw,pitch,roll,width,height,hfov_deg\n"
                                     << "DJI_0001.JPG,46.52,6.57,550,0,-90,0,4000,3000,84\n";
  const auto rows = ImportDjiCsv(dir + "/flight.csv", std::nullopt, 0.0);
  ASSERT_EQ(rows.size(), 1u);
  EXPECT_EQ(rows[0].id, "DJI_0001");
  const Eigen::Matrix3d r =
      EcefFromEnuRotation(46.52, 6.57).transpose() * rows[0].ecef_from_cam->RotationMatrix();
  EXPECT_NEAR(r(2, 2), -1.0, 1e-12);  // nadir: camera z = down
  EXPECT_NEAR(rows[0].camera.fx, 2000 / std::tan(42 * M_PI / 180), 1e-6);
}

TEST(Queries, CrossLocImport) {
  const std::string dir = test::MakeTempDir("crossloc");
  for (const char* sub : {"rgb", "poses", "calibration"})
    fs::create_directories(dir + "/test/" + sub);
  cv::Mat img(48, 64, CV_8UC3, cv::Scalar(1, 2, 3));
  cv::imwrite(dir + "/test/rgb/f0001.png", img);
  std::ofstream(dir + "/test/calibration/f0001.txt") << "480.5\n";
  std::ofstream(dir + "/test/poses/f0001.txt") << "1 0 0 10\n0 1 0 20\n0 0 1 30\n0 0 0 1\n";
  const auto rows = ImportCrossLoc(dir, "test", {4e6, 5e5, 4.7e6});
  ASSERT_EQ(rows.size(), 1u);
  EXPECT_EQ(rows[0].camera.width, 64);
  EXPECT_EQ(rows[0].camera.fx, 480.5);
  EXPECT_EQ(rows[0].ecef_from_cam->translation, Eigen::Vector3d(4e6 + 10, 5e5 + 20, 4.7e6 + 30));
  EXPECT_EQ(ReadQueriesCsv(dir + "/queries.csv").size(), 1u);
}

TEST(Queries, SimulatedFlightHasGroundTruth) {
  WorldOptions wo = WorldPreset("urban");
  wo.size_m = 240;
  wo.texel_m = 0.5;
  wo.variant = 1;
  const Mesh variant = MakeSyntheticWorld(wo);
  const Renderer renderer(variant, 2);
  FlightOptions fo;
  fo.num_images = 4;
  fo.camera = PinholeCamera::FromHorizontalFov(64, 48, 70);
  fo.progress = false;
  const std::string dir = test::MakeTempDir("flight");
  const auto rows = SimulateFlight(renderer, 120, dir, fo);
  ASSERT_EQ(rows.size(), 4u);
  for (const auto& q : rows) {
    ASSERT_TRUE(q.ecef_from_cam);
    EXPECT_TRUE(fs::exists(dir + "/" + q.image));
    const double h = EcefToGeodetic(q.ecef_from_cam->translation).h_m;
    EXPECT_GE(h, fo.altitude_min_m - 1e-6);
    EXPECT_LE(h, fo.altitude_max_m + 1e-6);
  }
  // Deterministic: a second folder gets the same poses and bytes.
  const std::string dir2 = test::MakeTempDir("flight2");
  const auto again = SimulateFlight(renderer, 120, dir2, fo);
  EXPECT_EQ(again[2].ecef_from_cam->translation, rows[2].ecef_from_cam->translation);
  EXPECT_EQ(ReadFileToString(dir + "/" + rows[2].image),
            ReadFileToString(dir2 + "/" + again[2].image));
}

}  // namespace
}  // namespace rim
