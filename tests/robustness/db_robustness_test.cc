// Issue 17: hostile or careless inputs to the database layer. Each case gives an input, the words
// the error must contain (the file and what is wrong) and checks that nothing was written.
//   - coordinate-map headers are range-checked before any allocation (item 4)
//   - manifest paths stay inside their folder (item 5)
//   - coordinate-map headers agree with views.csv and area.json (item 3)
//   - a resumed render only keeps views rendered with this request's pose and camera (item 1)
//   - leftovers: stale temporaries removed, no half-made database after an error (item 7)
#include <gtest/gtest.h>

#include <sys/wait.h>
#include <unistd.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <limits>

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include "data/core/check.h"
#include "data/core/fs.h"
#include "data/db/coord_map.h"
#include "data/db/csv.h"
#include "data/dbbuild/build.h"
#include "data/db/database.h"
#include "data/db/queries.h"
#include "data/mesh/world.h"
#include "tests/test_util.h"

namespace rim {
namespace {
namespace fs = std::filesystem;

using test::ErrorOf;

#define EXPECT_HAS(text, words) \
  EXPECT_NE((text).find(words), std::string::npos) << "message: " << (text)

// ---- coordinate-map headers (item 4) ----

// Header offsets (coord_map.h): width 8, height 12, fx 16, fy 24, cx 32, cy 40, qw 48, qx 56, qy
// 64, qz 72, t 80/88/96, origin 104/112/120, depth_min 128, depth_step 136, num_valid 144, packed
// 152.
template <typename T>
void Patch(std::string* s, size_t offset, T v) {
  std::memcpy(&(*s)[offset], &v, sizeof(T));
}

const PinholeCamera kCam = PinholeCamera::FromFocal(8, 6, 10.0);

std::string ValidMap() {
  std::vector<float> depth(48, 100.0f);
  depth[3] = NAN;
  return CoordinateMap::FromDepth(kCam, Rigid3d(), Eigen::Vector3d(1, 2, 3), depth).Encode();
}

// Both readers refuse the file with the given words and its path.
void ExpectRefused(const std::string& bytes, const std::string& words) {
  const std::string dir = test::MakeTempDir("rob-cmap");
  const std::string path = dir + "/hostile.rcm";
  WriteFileAtomic(path, bytes);
  for (bool header : {false, true}) {
    const std::string e =
        ErrorOf([&] { header ? CoordinateMap::ReadHeader(path) : CoordinateMap::Read(path); });
    EXPECT_HAS(e, "hostile.rcm");
    EXPECT_HAS(e, words);
    EXPECT_EQ(e.find("NOT A rim::Error"), std::string::npos) << e;
  }
  fs::remove_all(dir);
}

TEST(CoordMapHeader, ValidMapStillReads) {
  const std::string dir = test::MakeTempDir("rob-cmap-ok");
  WriteFileAtomic(dir + "/ok.rcm", ValidMap());
  const CoordinateMap m = CoordinateMap::Read(dir + "/ok.rcm");
  EXPECT_EQ(m.num_valid(), 47);
  EXPECT_EQ(CoordinateMap::ReadHeader(dir + "/ok.rcm").width(), 8);
  fs::remove_all(dir);
}

TEST(CoordMapHeader, DepthStepMustBePositiveFiniteAndAtMostOneMetre) {
  for (double step : {1e9, 1.5, 0.0, -1e-3, std::numeric_limits<double>::quiet_NaN(),
                      std::numeric_limits<double>::infinity()}) {
    std::string s = ValidMap();
    Patch(&s, 136, step);
    ExpectRefused(s, "depth step");
  }
  std::string s = ValidMap();
  Patch(&s, 128, std::numeric_limits<double>::quiet_NaN());
  ExpectRefused(s, "depth_min");
}

TEST(CoordMapHeader, QuaternionMustBeUnitAndFinite) {
  std::string zero = ValidMap();
  Patch(&zero, 48, 0.0);  // (0, 0, 0, 0)
  ExpectRefused(zero, "not a unit quaternion");
  std::string nan = ValidMap();
  Patch(&nan, 56, std::numeric_limits<double>::quiet_NaN());
  ExpectRefused(nan, "not a unit quaternion");
  std::string scaled = ValidMap();
  Patch(&scaled, 48, 1.0 + 1e-4);
  ExpectRefused(scaled, "not a unit quaternion");
}

TEST(CoordMapHeader, PoseOriginAndIntrinsicsMustBeFinite) {
  std::string t = ValidMap();
  Patch(&t, 88, std::numeric_limits<double>::infinity());
  ExpectRefused(t, "camera position is not finite");
  std::string o = ValidMap();
  Patch(&o, 112, std::numeric_limits<double>::quiet_NaN());
  ExpectRefused(o, "area origin is not finite");
  std::string f = ValidMap();
  Patch(&f, 16, -5.0);
  ExpectRefused(f, "bad camera");
  std::string c = ValidMap();
  Patch(&c, 40, std::numeric_limits<double>::quiet_NaN());
  ExpectRefused(c, "bad camera");
}

TEST(CoordMapHeader, SizeIsBoundedAndMustFitThePayload) {
  // 30000 x 30000 and 0x7FFFFFFF: refused by the bound, nothing allocated (no bad_alloc).
  for (uint32_t side : {30000u, 0x7FFFFFFFu, 0u}) {
    std::string s = ValidMap();
    Patch(&s, 8, side);
    Patch(&s, 12, side);
    ExpectRefused(s, "out of range");
  }
  // Within the bound but far more pixels than a tiny payload can hold (deflate <= 1032:1).
  std::string big = ValidMap();
  Patch<uint32_t>(&big, 8, 16000);
  Patch<uint32_t>(&big, 12, 16000);
  ExpectRefused(big, "cannot hold");
  // A 64 x 1 map over a 48-pixel payload: the payload no longer decodes to the size.
  std::string wide = ValidMap();
  Patch<uint32_t>(&wide, 8, 64);
  Patch<uint32_t>(&wide, 12, 1);
  const std::string dir = test::MakeTempDir("rob-cmap-wide");
  WriteFileAtomic(dir + "/wide.rcm", wide);
  EXPECT_HAS(ErrorOf([&] { CoordinateMap::Read(dir + "/wide.rcm"); }),
             "corrupt coordinate payload");
  fs::remove_all(dir);
}

TEST(CoordMapHeader, ValidCountAndPayloadSizeMustMatch) {
  std::string s = ValidMap();
  Patch<int64_t>(&s, 144, 49);  // more valid pixels than 8 x 6
  ExpectRefused(s, "valid pixels");
  std::string neg = ValidMap();
  Patch<int64_t>(&neg, 144, -1);
  ExpectRefused(neg, "valid pixels");
  std::string packed = ValidMap();
  Patch<uint64_t>(&packed, 152, std::numeric_limits<uint64_t>::max() - 8);  // wraps pos + packed
  ExpectRefused(packed, "truncated");
  ExpectRefused(ValidMap() + "x", "trailing bytes");
  ExpectRefused(ValidMap().substr(0, 170), "truncated");
}

// ---- a hand-made, self-consistent database ----

const Geodetic kOrigin{46.5, 6.6, 400};

ViewRow MakeRow(int k, const EnuFrame& area) {
  ViewRow r;
  r.index = k;
  r.id = "v" + std::to_string(k);
  r.image = "images/" + r.id + ".png";
  r.coords = "coords/" + r.id + ".rcm";
  r.position = area.EnuToGeodetic({20.0 * k, 0, 150});
  r.attitude = {90.0 * k, -90, 0};
  r.ecef_from_cam = EcefFromCamPose(r.position, r.attitude);
  r.camera = kCam;
  r.valid_fraction = 1;
  return r;
}

void WriteView(const std::string& dir, const ViewRow& r, const PinholeCamera& cam,
               const Rigid3d& pose, const Eigen::Vector3d& origin) {
  cv::imwrite(dir + "/" + r.image, cv::Mat(cam.height, cam.width, CV_8UC3, cv::Scalar(10, 20, 30)));
  std::vector<float> depth(static_cast<size_t>(cam.width) * cam.height, 150.0f);
  CoordinateMap::FromDepth(cam, pose, origin, depth).Write(dir + "/" + r.coords);
}

// Two views, images and coordinate maps agreeing with views.csv and area.json.
std::string MakeDb(std::vector<ViewRow>* rows_out = nullptr) {
  const std::string dir = test::MakeTempDir("rob-db");
  fs::create_directories(dir + "/images");
  fs::create_directories(dir + "/coords");
  const EnuFrame area(kOrigin);
  WriteAreaJson(dir + "/area.json", area, "test");
  std::vector<ViewRow> rows = {MakeRow(0, area), MakeRow(1, area)};
  for (const ViewRow& r : rows) WriteView(dir, r, r.camera, r.ecef_from_cam, area.origin_ecef());
  WriteViewsCsv(dir + "/views.csv", rows);
  if (rows_out) *rows_out = rows;
  return dir;
}

// Replaces `from` by `to` in the first data row of a CSV file.
void EditRow(const std::string& path, const std::string& from, const std::string& to) {
  std::string csv = ReadFileToString(path);
  const size_t row = csv.find('\n') + 1;
  const size_t at = csv.find(from, row);
  ASSERT_NE(at, std::string::npos) << from;
  csv.replace(at, from.size(), to);
  WriteFileAtomic(path, csv);
}

TEST(ManifestPaths, ConsistentDatabaseOpens) {
  const std::string dir = MakeDb();
  const ReferenceDb db = ReferenceDb::Open(dir);
  ASSERT_EQ(db.views().size(), 2u);
  EXPECT_EQ(db.LoadCoordinates(1).num_valid(), 48);
  fs::remove_all(dir);
}

TEST(ManifestPaths, ViewPathsMustBeRelativeAndInside) {
  struct Case {
    std::string from, to, words;
  };
  const std::vector<Case> cases = {
      {"images/v0.png", "../../../../etc/passwd", "leaves the manifest's folder"},
      {"images/v0.png", "/etc/passwd", "is absolute"},
      {"images/v0.png", "images/../../v0.png", "leaves the manifest's folder"},
      {"images/v0.png", "images/..", "leaves the manifest's folder"},
      {"coords/v0.rcm", "../coords/v0.rcm", "leaves the manifest's folder"},
      {"coords/v0.rcm", "/tmp/v0.rcm", "is absolute"},
  };
  for (const Case& c : cases) {
    const std::string dir = MakeDb();
    EditRow(dir + "/views.csv", c.from, c.to);
    const std::string e = ErrorOf([&] { ReferenceDb::Open(dir); });
    EXPECT_HAS(e, "views.csv' row 2 (id v0)");
    EXPECT_HAS(e, c.words);
    EXPECT_HAS(e, c.to);
    EXPECT_HAS(e, c.from.substr(0, 6) == "images" ? "image path" : "coords path");
    fs::remove_all(dir);
  }
  // A path that stays inside after normalisation is accepted (and normalised).
  const std::string dir = MakeDb();
  EditRow(dir + "/views.csv", "images/v0.png", "./images/sub/../v0.png");
  EXPECT_EQ(ReferenceDb::Open(dir).views()[0].image, "images/v0.png");
  fs::remove_all(dir);
}

TEST(ManifestPaths, QueryImagesMustBeRelativeAndInside) {
  const std::string dir = test::MakeTempDir("rob-queries");
  const std::string header = "id,image,width,height,fx,fy,cx,cy,x_ecef,y_ecef,z_ecef,qw,qx,qy,qz\n";
  for (const auto& [path, words] : std::vector<std::pair<std::string, std::string>>{
           {"../../etc/passwd", "leaves the manifest's folder"},
           {"/etc/passwd", "is absolute"},
           {"images/../../q.jpg", "leaves the manifest's folder"}}) {
    std::ofstream(dir + "/queries.csv")
        << header << "q0,images/q0.jpg,640,480,500,500,320,240,,,,,,,\n"
        << "q1," << path << ",640,480,500,500,320,240,,,,,,,\n";
    const std::string e = ErrorOf([&] { ReadQueriesCsv(dir + "/queries.csv"); });
    EXPECT_HAS(e, "queries.csv' row 3 (query q1)");
    EXPECT_HAS(e, words);
    EXPECT_HAS(e, path);
  }
  std::ofstream(dir + "/queries.csv")
      << header << "q0,./images/q0.jpg,640,480,500,500,320,240,,,,,,,\n";
  EXPECT_EQ(ReadQueriesCsv(dir + "/queries.csv").at(0).image, "images/q0.jpg");
  fs::remove_all(dir);
}

// ---- cross-checks between coordinate maps, views.csv and area.json (item 3) ----

// Rewrites view 1's coordinate map with another camera / pose / origin; Open and LoadCoordinates
// (the localizer's lazy path) both refuse it naming the view and what differs.
void ExpectMismatch(const std::function<void(const ViewRow&, const EnuFrame&, PinholeCamera*,
                                             Rigid3d*, Eigen::Vector3d*)>& change,
                    const std::string& words) {
  std::vector<ViewRow> rows;
  const std::string dir = MakeDb(&rows);
  const EnuFrame area(kOrigin);
  PinholeCamera cam = rows[1].camera;
  Rigid3d pose = rows[1].ecef_from_cam;
  Eigen::Vector3d origin = area.origin_ecef();
  change(rows[1], area, &cam, &pose, &origin);
  WriteView(dir, rows[1], cam, pose, origin);
  const std::string e = ErrorOf([&] { ReferenceDb::Open(dir); });
  EXPECT_HAS(e, "views.csv' row 3 (id v1)");
  EXPECT_HAS(e, "coords/v1.rcm");
  EXPECT_HAS(e, words);
  const ReferenceDb lazy = ReferenceDb::Open(dir, /*require_coordinates=*/false);
  EXPECT_HAS(ErrorOf([&] { lazy.LoadCoordinates(1); }), words);
  EXPECT_EQ(lazy.LoadCoordinates(0).num_valid(), 48);  // the other view is fine
  fs::remove_all(dir);
}

TEST(CrossChecks, CoordinateMapSizeMustMatchTheRow) {
  ExpectMismatch([](auto&, auto&, PinholeCamera* c, Rigid3d*,
                    Eigen::Vector3d*) { *c = PinholeCamera::FromFocal(64, 1, 10); },
                 "is 64x1 but the row declares 8x6");
}

TEST(CrossChecks, CoordinateMapIntrinsicsMustMatchTheRow) {
  ExpectMismatch([](auto&, auto&, PinholeCamera* c, Rigid3d*, Eigen::Vector3d*) { c->fx *= 1.01; },
                 "intrinsics");
}

TEST(CrossChecks, CoordinateMapPoseMustMatchTheRow) {
  ExpectMismatch([](auto&, auto&, PinholeCamera*, Rigid3d* p,
                    Eigen::Vector3d*) { p->translation.x() += 1000; },
                 "camera position 1000 m away");
  ExpectMismatch([](auto&, auto&, PinholeCamera*, Rigid3d* p,
                    Eigen::Vector3d*) { p->translation.z() += 0.02; },
                 "camera position");
  ExpectMismatch(
      [](const ViewRow& r, auto&, PinholeCamera*, Rigid3d* p, Eigen::Vector3d*) {
        *p = EcefFromCamPose(r.position, {r.attitude.yaw_deg + 90, r.attitude.pitch_deg, 0});
      },
      "camera rotation");
}

TEST(CrossChecks, CoordinateMapOriginMustMatchAreaJson) {
  ExpectMismatch(
      [](auto&, auto&, PinholeCamera*, Rigid3d*, Eigen::Vector3d* o) {
        *o = EnuFrame({kOrigin.lat_deg + 0.01, kOrigin.lon_deg, kOrigin.h_m}).origin_ecef();
      },
      "area origin");
  // area.json moved by 0.01 degrees instead: every view disagrees; the first is named.
  const std::string dir = MakeDb();
  WriteAreaJson(dir + "/area.json",
                EnuFrame({kOrigin.lat_deg + 0.01, kOrigin.lon_deg, kOrigin.h_m}), "moved");
  const std::string e = ErrorOf([&] { ReferenceDb::Open(dir); });
  EXPECT_HAS(e, "(id v0)");
  EXPECT_HAS(e, "area origin");
  fs::remove_all(dir);
}

TEST(CrossChecks, TolerancesAcceptTinyDifferences) {
  // 5 mm: inside the 1 cm tolerance.
  std::vector<ViewRow> rows;
  const std::string dir = MakeDb(&rows);
  Rigid3d pose = rows[1].ecef_from_cam;
  pose.translation.x() += 0.005;
  WriteView(dir, rows[1], rows[1].camera, pose, EnuFrame(kOrigin).origin_ecef());
  EXPECT_EQ(ReferenceDb::Open(dir).views().size(), 2u);
  fs::remove_all(dir);
}

// ---- render resume identity (item 1) and leftovers (item 7) ----

const Mesh& TinyWorld() {
  static const Mesh m = [] {
    WorldOptions o = WorldPreset("train");
    o.size_m = 180;
    o.texel_m = 0.5;
    return MakeSyntheticWorld(o);
  }();
  return m;
}

GridOptions TinyGrid(std::vector<double> yaws) {
  GridOptions g;
  g.x_min = g.y_min = -40;
  g.x_max = g.y_max = 40;
  g.spacing_m = 40;
  g.altitudes_m = {560};
  g.pitches_deg = {-90};
  g.yaws_deg = std::move(yaws);
  return g;
}

BuildOptions TinyOptions() {
  BuildOptions o;
  o.camera = PinholeCamera::FromHorizontalFov(64, 48, 60.0);
  o.progress = false;
  return o;
}

TEST(RenderResume, AnotherRequestIsRefusedAndNothingIsWritten) {
  const Renderer renderer(TinyWorld(), 2);
  const std::string dir = test::MakeTempDir("rob-resume");
  const BuildReport first =
      BuildDatabase(renderer, GridViews(TinyWorld().area, TinyGrid({0, 90})), dir, TinyOptions());
  ASSERT_EQ(first.rendered, 18);
  const std::string manifest = ReadFileToString(dir + "/views.csv");

  // The reproduction: yaws 0,90 then 0,180 used to print "rendered 0, resumed 18".
  std::string e = ErrorOf([&] {
    BuildDatabase(renderer, GridViews(TinyWorld().area, TinyGrid({0, 180})), dir, TinyOptions());
  });
  EXPECT_HAS(e, "cannot resume");
  EXPECT_HAS(e, "_y1");  // the view id of the second yaw
  EXPECT_HAS(e, "camera rotation");
  EXPECT_HAS(e, "--overwrite");
  // Another altitude, another field of view.
  GridOptions higher = TinyGrid({0, 90});
  higher.altitudes_m = {600};
  e = ErrorOf(
      [&] { BuildDatabase(renderer, GridViews(TinyWorld().area, higher), dir, TinyOptions()); });
  EXPECT_HAS(e, "camera position 40");
  BuildOptions wide = TinyOptions();
  wide.camera = PinholeCamera::FromHorizontalFov(64, 48, 70.0);
  e = ErrorOf([&] {
    BuildDatabase(renderer, GridViews(TinyWorld().area, TinyGrid({0, 90})), dir, wide);
  });
  EXPECT_HAS(e, "intrinsics");
  // Nothing written: the manifest is the first run's and still agrees with every coordinate map.
  EXPECT_EQ(ReadFileToString(dir + "/views.csv"), manifest);
  EXPECT_EQ(ReferenceDb::Open(dir).views().size(), 18u);

  // The same request still resumes everything.
  const BuildReport again =
      BuildDatabase(renderer, GridViews(TinyWorld().area, TinyGrid({0, 90})), dir, TinyOptions());
  EXPECT_EQ(again.rendered, 0);
  EXPECT_EQ(again.resumed, 18);

  // --overwrite: only the views that differ (yaw 90 -> 180) are rendered again.
  BuildOptions over = TinyOptions();
  over.overwrite = true;
  const BuildReport r =
      BuildDatabase(renderer, GridViews(TinyWorld().area, TinyGrid({0, 180})), dir, over);
  EXPECT_EQ(r.rendered, 9);
  EXPECT_EQ(r.resumed, 9);
  const ReferenceDb db = ReferenceDb::Open(dir);  // every header agrees with views.csv
  ASSERT_EQ(db.views().size(), 18u);
  for (size_t i = 0; i < db.views().size(); ++i) {
    if (db.views()[i].iyaw == 1) {
      EXPECT_NEAR(db.views()[i].attitude.yaw_deg, 180, 1e-9);
    }
    EXPECT_EQ(db.LoadCoordinates(i).width(), 64);
  }
  fs::remove_all(dir);
}

TEST(RenderResume, DroppedMarkersRememberTheirRequest) {
  const Renderer renderer(TinyWorld(), 2);
  const std::string dir = test::MakeTempDir("rob-dropped");
  GridOptions g;
  g.x_min = g.x_max = g.y_min = g.y_max = 0;
  g.altitudes_m = {560};
  g.pitches_deg = {0};  // horizontal: mostly sky, dropped
  g.yaws_deg = {0};
  const BuildReport r = BuildDatabase(renderer, GridViews(TinyWorld().area, g), dir, TinyOptions());
  ASSERT_EQ(r.dropped, 1);
  EXPECT_EQ(BuildDatabase(renderer, GridViews(TinyWorld().area, g), dir, TinyOptions()).rendered,
            0);
  g.pitches_deg = {-90};  // same id, another view: the old drop must not be trusted
  const std::string e =
      ErrorOf([&] { BuildDatabase(renderer, GridViews(TinyWorld().area, g), dir, TinyOptions()); });
  EXPECT_HAS(e, "cannot resume");
  EXPECT_HAS(e, ".dropped");
  BuildOptions over = TinyOptions();
  over.overwrite = true;
  const BuildReport o = BuildDatabase(renderer, GridViews(TinyWorld().area, g), dir, over);
  EXPECT_EQ(o.rendered, 1);
  EXPECT_EQ(o.kept, 1);
  EXPECT_EQ(o.dropped, 0);
  fs::remove_all(dir);
}

TEST(RenderResume, DamagedCoordinateMapIsNotResumedSilently) {
  const Renderer renderer(TinyWorld(), 2);
  const std::string dir = test::MakeTempDir("rob-damaged");
  GridOptions g = TinyGrid({0});
  g.x_max = g.y_max = -40;  // one view
  const auto views = GridViews(TinyWorld().area, g);
  ASSERT_EQ(BuildDatabase(renderer, views, dir, TinyOptions()).rendered, 1);
  const std::string coords = dir + "/coords/" + views[0].id + ".rcm";
  std::string bytes = ReadFileToString(coords);
  Patch(&bytes, 136, 1e9);  // depth step
  WriteFileAtomic(coords, bytes);
  const std::string manifest = ReadFileToString(dir + "/views.csv");
  const std::string e = ErrorOf([&] { BuildDatabase(renderer, views, dir, TinyOptions()); });
  EXPECT_HAS(e, "cannot resume");
  EXPECT_HAS(e, "depth step");
  EXPECT_HAS(e, views[0].id + ".rcm");
  EXPECT_EQ(ReadFileToString(dir + "/views.csv"), manifest);
  BuildOptions over = TinyOptions();
  over.overwrite = true;
  EXPECT_EQ(BuildDatabase(renderer, views, dir, over).rendered, 1);
  EXPECT_EQ(ReferenceDb::Open(dir).LoadCoordinates(0).depth_step(), 1e-3);
  fs::remove_all(dir);
}

TEST(RenderResume, TruncatedImageOrFlippedPayloadIsNotResumed) {
  const Renderer renderer(TinyWorld(), 2);
  const std::string dir = test::MakeTempDir("rob-damaged-view");
  GridOptions g = TinyGrid({0});
  g.x_max = g.y_max = -40;  // one view
  const auto views = GridViews(TinyWorld().area, g);
  ASSERT_EQ(BuildDatabase(renderer, views, dir, TinyOptions()).rendered, 1);
  BuildOptions over = TinyOptions();
  over.overwrite = true;
  // A truncated JPEG (issue 17, item 7: "a resumed render keeps a truncated JPEG").
  const std::string image = dir + "/images/" + views[0].id + ".jpg";
  const std::string jpg = ReadFileToString(image);
  WriteFileAtomic(image, jpg.substr(0, jpg.size() / 2));
  std::string e = ErrorOf([&] { BuildDatabase(renderer, views, dir, TinyOptions()); });
  EXPECT_HAS(e, "cannot resume: view " + views[0].id);
  EXPECT_HAS(e, views[0].id + ".jpg' is truncated or corrupt");
  EXPECT_HAS(e, "--overwrite");
  EXPECT_EQ(BuildDatabase(renderer, views, dir, over).rendered, 1);
  EXPECT_EQ(ReadFileToString(image).size(), jpg.size());
  // A bit flipped in the coordinate map's compressed payload (its header still reads).
  const std::string coords = dir + "/coords/" + views[0].id + ".rcm";
  std::string bytes = ReadFileToString(coords);
  bytes[bytes.size() - 9] = static_cast<char>(bytes[bytes.size() - 9] ^ 0x10);
  WriteFileAtomic(coords, bytes);
  EXPECT_NO_THROW(CoordinateMap::ReadHeader(coords));
  e = ErrorOf([&] { BuildDatabase(renderer, views, dir, TinyOptions()); });
  EXPECT_HAS(e, "cannot resume: view " + views[0].id);
  EXPECT_HAS(e, views[0].id + ".rcm");
  EXPECT_EQ(BuildDatabase(renderer, views, dir, over).rendered, 1);
  EXPECT_EQ(BuildDatabase(renderer, views, dir, TinyOptions()).resumed, 1);
  fs::remove_all(dir);
}

pid_t DeadPid() {
  const pid_t pid = ::fork();
  if (pid == 0) ::_exit(0);
  int status = 0;
  ::waitpid(pid, &status, 0);
  return pid;
}

TEST(RenderLeftovers, StaleTemporariesAreRemovedOnStart) {
  const Renderer renderer(TinyWorld(), 2);
  const std::string dir = test::MakeTempDir("rob-tmp");
  fs::create_directories(dir + "/images");
  fs::create_directories(dir + "/coords");
  const std::string dead = std::to_string(DeadPid()), alive = std::to_string(::getpid());
  for (const std::string& f : std::vector<std::string>{
           "images/g0000_0000_a0_p0_y0.jpg.tmp-" + dead, "coords/x.rcm.tmp-" + dead,
           "views.csv.tmp-" + dead, "images/busy.jpg.tmp-" + alive, "images/keep.tmp-notapid"})
    WriteFileAtomic(dir + "/" + f, "half");
  GridOptions g = TinyGrid({0});
  g.x_max = g.y_max = -40;  // one view
  const BuildReport r = BuildDatabase(renderer, GridViews(TinyWorld().area, g), dir, TinyOptions());
  EXPECT_EQ(r.stale_temp_removed, 3);
  EXPECT_FALSE(fs::exists(dir + "/images/g0000_0000_a0_p0_y0.jpg.tmp-" + dead));
  EXPECT_FALSE(fs::exists(dir + "/coords/x.rcm.tmp-" + dead));
  EXPECT_FALSE(fs::exists(dir + "/views.csv.tmp-" + dead));
  EXPECT_TRUE(
      fs::exists(dir + "/images/busy.jpg.tmp-" + alive));  // a running process may still rename it
  EXPECT_TRUE(fs::exists(dir + "/images/keep.tmp-notapid"));
  fs::remove_all(dir);
}

TEST(RenderLeftovers, NoHalfMadeDatabaseAfterAnError) {
  const Renderer renderer(TinyWorld(), 2);
  const std::string parent = test::MakeTempDir("rob-half");
  // --width 100000: refused before anything is created.
  BuildOptions huge = TinyOptions();
  huge.camera = PinholeCamera::FromHorizontalFov(100000, 48, 60.0);
  const auto views = GridViews(TinyWorld().area, TinyGrid({0}));
  std::string e = ErrorOf([&] { BuildDatabase(renderer, views, parent + "/db", huge); });
  EXPECT_HAS(e, "too large");
  EXPECT_FALSE(fs::exists(parent + "/db"));
  // An error after the folder was made (the manifest cannot be written): the new folder goes again.
  BuildOptions bad = TinyOptions();
  bad.manifest = "missing-folder/views.csv";
  e = ErrorOf([&] { BuildDatabase(renderer, {}, parent + "/db2", bad); });
  EXPECT_HAS(e, "cannot create");
  EXPECT_FALSE(fs::exists(parent + "/db2"));
  // A folder that existed before is left alone.
  fs::create_directories(parent + "/db3");
  ErrorOf([&] { BuildDatabase(renderer, {}, parent + "/db3", bad); });
  EXPECT_TRUE(fs::exists(parent + "/db3"));
  fs::remove_all(parent);
}

}  // namespace
}  // namespace rim
