// Drone photos imported from their own metadata (data/photos/photos.h): the EXIF and XMP are
// written by the exiv2 command-line tool (Debian's `exiv2`, installed by scripts/setup), never by
// our own code, so the reader meets what real tools write. A rendered view's true pose goes in as
// DJI metadata and comes back to 1 cm / 0.01 deg; DJI's attitude convention is pinned; the EXIF GPS
// and focal-length fallbacks, unposed photos, --require-pose, corrupt files, contradictory values,
// duplicate names, the vertical offset and the geoid are checked.
#include "data/photos/photos.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include <Eigen/Geometry>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include "data/commands.h"
#include "data/core/check.h"
#include "data/core/fs.h"
#include "data/dbbuild/flight.h"
#include "data/db/queries.h"
#include "data/mesh/world.h"
#include "tests/cli_util.h"
#include "tests/test_util.h"

namespace rim {
namespace {
namespace fs = std::filesystem;

using test::ErrorOf;

bool HaveExiv2() { return std::system("command -v exiv2 >/dev/null 2>&1") == 0; }

#define REQUIRE_EXIV2() \
  if (!HaveExiv2()) GTEST_SKIP() << "the exiv2 tool is not on PATH (scripts/setup installs it)"

// Writes tags into `file` with the exiv2 tool: each entry is one exiv2 -M command, e.g.
// "set Xmp.drone-dji.GimbalYawDegree XmpText 45.0" (the drone-dji namespace is registered first).
void Exiv2(const std::string& file, const std::vector<std::string>& commands) {
  std::string cmd = "exiv2 -q -M'reg drone-dji http://www.dji.com/drone-dji/1.0/'";
  for (const std::string& c : commands) cmd += " -M'" + c + "'";
  cmd += " '" + file + "'";
  ASSERT_EQ(std::system(cmd.c_str()), 0) << cmd;
}

std::string Num(double v, int decimals) {
  char buf[64];
  std::snprintf(buf, sizeof(buf), "%+.*f", decimals, v);
  return buf;
}

// A plain JPEG (no metadata) of the given size.
void WriteJpeg(const std::string& path, int width = 64, int height = 48) {
  fs::create_directories(fs::path(path).parent_path());
  cv::Mat img(height, width, CV_8UC3, cv::Scalar(40, 90, 160));
  ASSERT_TRUE(cv::imwrite(path, img));
}

std::vector<std::string> DjiTags(double lat, double lon, double alt, double yaw, double pitch,
                                 double roll) {
  return {"set Xmp.drone-dji.GpsLatitude XmpText " + Num(lat, 12),
          "set Xmp.drone-dji.GpsLongitude XmpText " + Num(lon, 12),
          "set Xmp.drone-dji.AbsoluteAltitude XmpText " + Num(alt, 6),
          "set Xmp.drone-dji.GimbalYawDegree XmpText " + Num(yaw, 9),
          "set Xmp.drone-dji.GimbalPitchDegree XmpText " + Num(pitch, 9),
          "set Xmp.drone-dji.GimbalRollDegree XmpText " + Num(roll, 9)};
}

std::vector<std::string> Concat(std::vector<std::string> a, const std::vector<std::string>& b) {
  a.insert(a.end(), b.begin(), b.end());
  return a;
}

double AngleDeg(const Eigen::Quaterniond& a, const Eigen::Quaterniond& b) {
  return a.angularDistance(b) * 180 / M_PI;
}

// The camera axes in the ENU frame at the camera.
Eigen::Matrix3d EnuFromCam(const Rigid3d& ecef_from_cam) {
  const Geodetic g = EcefToGeodetic(ecef_from_cam.translation);
  return EcefFromEnuRotation(g.lat_deg, g.lon_deg).transpose() * ecef_from_cam.RotationMatrix();
}

const Mesh& World() {
  static const Mesh m = [] {
    WorldOptions o = WorldPreset("urban");
    o.size_m = 240;
    o.texel_m = 0.5;
    o.variant = 1;
    return MakeSyntheticWorld(o);
  }();
  return m;
}

TEST(Photos, RenderedViewsImportToTheirTruePoses) {
  REQUIRE_EXIV2();
  // Rendered views with known poses: a simulated flight's queries.csv and its JPEGs.
  const Renderer renderer(World(), 2);
  FlightOptions fo;
  fo.num_images = 3;
  fo.camera = PinholeCamera::FromHorizontalFov(96, 72, 70);
  fo.camera.cx = 47.25;  // an off-centre principal point goes through CalibratedOpticalCenter
  fo.camera.cy = 36.5;
  fo.write_coords = false;
  fo.progress = false;
  const std::string flight = test::MakeTempDir("photos-flight");
  ASSERT_EQ(SimulateFlight(renderer, 120, flight, fo).size(), 3u);
  const std::vector<QueryRow> truth = ReadQueriesCsv(flight + "/queries.csv");
  ASSERT_EQ(truth.size(), 3u);

  const std::string dir = test::MakeTempDir("photos-dji");
  for (const QueryRow& t : truth) {
    const std::string photo = dir + "/DCIM/" + t.id + ".JPG";
    fs::create_directories(dir + "/DCIM");
    fs::copy_file(flight + "/" + t.image, photo);
    Geodetic g;
    YawPitchRoll ypr;
    GeodeticAttitudeFromPose(*t.ecef_from_cam, &g, &ypr);
    ypr.pitch_deg = std::clamp(ypr.pitch_deg, -90.0, 90.0);  // -90 may come back as -90 - 1e-14
    Exiv2(photo,
          Concat(DjiTags(g.lat_deg, g.lon_deg, g.h_m, ypr.yaw_deg, ypr.pitch_deg, ypr.roll_deg),
                 {"set Xmp.drone-dji.FlightYawDegree XmpText +12.3",  // the aircraft's: ignored
                  "set Xmp.drone-dji.FlightPitchDegree XmpText -4.0",
                  "set Xmp.drone-dji.CalibratedFocalLength XmpText " + Num(t.camera.fx, 9),
                  "set Xmp.drone-dji.CalibratedOpticalCenterX XmpText " + Num(t.camera.cx, 6),
                  "set Xmp.drone-dji.CalibratedOpticalCenterY XmpText " + Num(t.camera.cy, 6)}));
  }

  // Through the command, as a user runs it; the result reads back as every consumer reads it.
  const std::string out = dir + "/queries.csv";
  ASSERT_EQ(test::CommandError(&AddDataCommands, {"import-queries", "--photos", dir, "--out", out}),
            "");
  const std::vector<QueryRow> rows = ReadQueriesCsv(out);
  ASSERT_EQ(rows.size(), truth.size());
  double worst_m = 0, worst_deg = 0;
  for (size_t i = 0; i < rows.size(); ++i) {
    const QueryRow& q = rows[i];
    const QueryRow& t = truth[i];
    EXPECT_EQ(q.id, t.id);
    EXPECT_EQ(q.image, "DCIM/" + t.id + ".JPG");
    EXPECT_EQ(q.camera.width, t.camera.width);
    EXPECT_EQ(q.camera.height, t.camera.height);
    EXPECT_NEAR(q.camera.fx, t.camera.fx, 1e-6);
    EXPECT_NEAR(q.camera.fy, t.camera.fy, 1e-6);
    EXPECT_NEAR(q.camera.cx, t.camera.cx, 1e-6);
    EXPECT_NEAR(q.camera.cy, t.camera.cy, 1e-6);
    ASSERT_TRUE(q.ecef_from_cam);
    worst_m =
        std::max(worst_m, (q.ecef_from_cam->translation - t.ecef_from_cam->translation).norm());
    worst_deg = std::max(worst_deg, AngleDeg(q.ecef_from_cam->rotation, t.ecef_from_cam->rotation));
  }
  EXPECT_LT(worst_m, 0.01);
  EXPECT_LT(worst_deg, 0.01);
  std::printf("[ measured ] photos: worst position error %.2e m, rotation %.2e deg\n", worst_m,
              worst_deg);

  // The same columns as the DJI-style CSV import writes.
  std::ifstream dji_in(out);
  std::string header;
  std::getline(dji_in, header);
  WriteQueriesCsv(dir + "/reference.csv", {truth[0]});
  std::ifstream ref_in(dir + "/reference.csv");
  std::string ref_header;
  std::getline(ref_in, ref_header);
  EXPECT_EQ(header, ref_header);

  // ... and feeds `rim positives` unchanged.
  const std::string positives = test::MakeTempDir("photos-positives");
  ASSERT_EQ(test::CommandError(&AddDataCommands,
                               {"positives", "--mesh", "synthetic:urban", "--world-size", "240",
                                "--world-texel", "0.5", "--queries", out, "--out", positives,
                                "--count", "1", "--width", "32", "--height", "24"}),
            "");
  EXPECT_TRUE(fs::exists(positives + "/views.csv"));
}

// DJI: yaw clockwise from north, pitch -90 = nadir (image top = the yaw direction), positive roll
// puts the image's right edge down. Pinned with the axes written out, not with attitude.h.
TEST(Photos, DjiAttitudeConvention) {
  REQUIRE_EXIV2();
  const std::string dir = test::MakeTempDir("photos-convention");
  struct Case {
    double yaw, pitch, roll;
    Eigen::Vector3d x, y, z;  // camera axes in ENU
  };
  const double c30 = std::cos(M_PI / 6), s30 = std::sin(M_PI / 6);
  const double c10 = std::cos(M_PI / 18), s10 = std::sin(M_PI / 18);
  const std::vector<Case> cases = {
      {0, -90, 0, {1, 0, 0}, {0, -1, 0}, {0, 0, -1}},             // nadir, top of image = north
      {90, -90, 0, {0, -1, 0}, {-1, 0, 0}, {0, 0, -1}},           // nadir, top of image = east
      {90, -30, 0, {0, -1, 0}, {-s30, 0, -c30}, {c30, 0, -s30}},  // east, 30 deg down
      {-90, 0, 0, {0, 1, 0}, {0, 0, -1}, {-1, 0, 0}},             // west, horizontal
      {0, 0, 10, {c10, 0, -s10}, {-s10, 0, -c10}, {0, 1, 0}},     // north, right edge down
  };
  for (size_t i = 0; i < cases.size(); ++i) {
    const Case& k = cases[i];
    const std::string photo = dir + "/p" + std::to_string(i) + ".jpg";
    WriteJpeg(photo);
    Exiv2(photo, Concat(DjiTags(46.5, 6.6, 500, k.yaw, k.pitch, k.roll),
                        {"set Xmp.drone-dji.FlightYawDegree XmpText +77.0",
                         "set Xmp.drone-dji.FlightRollDegree XmpText +5.0",
                         "set Xmp.drone-dji.CalibratedFocalLength XmpText 50"}));
  }
  const PhotoImport r = ImportPhotos(dir, dir + "/queries.csv", {});
  ASSERT_EQ(r.rows.size(), cases.size());
  EXPECT_EQ(r.position_from_xmp, static_cast<int>(cases.size()));
  for (size_t i = 0; i < cases.size(); ++i) {
    SCOPED_TRACE("case " + std::to_string(i));
    ASSERT_TRUE(r.rows[i].ecef_from_cam);
    const Eigen::Matrix3d m = EnuFromCam(*r.rows[i].ecef_from_cam);
    EXPECT_LT((m.col(0) - cases[i].x).norm(), 1e-9) << m;
    EXPECT_LT((m.col(1) - cases[i].y).norm(), 1e-9) << m;
    EXPECT_LT((m.col(2) - cases[i].z).norm(), 1e-9) << m;
    EXPECT_LT((r.rows[i].ecef_from_cam->translation - GeodeticToEcef({46.5, 6.6, 500})).norm(),
              1e-6);
  }
}

TEST(Photos, ExifGpsFallbackAndMisspelledLongitude) {
  REQUIRE_EXIV2();
  const std::string dir = test::MakeTempDir("photos-exif");
  const std::vector<std::string> gimbal = {"set Xmp.drone-dji.GimbalYawDegree XmpText +30.0",
                                           "set Xmp.drone-dji.GimbalPitchDegree XmpText -60.0",
                                           "set Xmp.drone-dji.GimbalRollDegree XmpText +0.0",
                                           "set Xmp.drone-dji.CalibratedFocalLength XmpText 50"};
  // EXIF GPS only: 46 deg 30' 36" S, 6 deg 36' 0" W, 432.1 m below sea level (Ref 1).
  WriteJpeg(dir + "/a.jpg");
  Exiv2(dir + "/a.jpg", Concat(gimbal, {"set Exif.GPSInfo.GPSLatitude Rational 46/1 30/1 36/1",
                                        "set Exif.GPSInfo.GPSLatitudeRef Ascii S",
                                        "set Exif.GPSInfo.GPSLongitude Rational 6/1 36/1 0/1",
                                        "set Exif.GPSInfo.GPSLongitudeRef Ascii W",
                                        "set Exif.GPSInfo.GPSAltitude Rational 4321/10",
                                        "set Exif.GPSInfo.GPSAltitudeRef Byte 1"}));
  // Older DJI firmware spells GpsLongtitude; XMP wins over EXIF.
  WriteJpeg(dir + "/b.jpg");
  Exiv2(dir + "/b.jpg", Concat(gimbal, {"set Xmp.drone-dji.GpsLatitude XmpText +22.5",
                                        "set Xmp.drone-dji.GpsLongtitude XmpText +113.9",
                                        "set Xmp.drone-dji.AbsoluteAltitude XmpText +105.25",
                                        "set Exif.GPSInfo.GPSLatitude Rational 1/1 0/1 0/1",
                                        "set Exif.GPSInfo.GPSLatitudeRef Ascii N"}));
  const PhotoMetadata a = ReadPhotoMetadata(dir + "/a.jpg");
  EXPECT_NEAR(*a.lat_deg, -(46 + 30 / 60.0 + 36 / 3600.0), 1e-12);
  EXPECT_NEAR(*a.lon_deg, -6.6, 1e-12);
  EXPECT_NEAR(*a.height_m, -432.1, 1e-12);
  EXPECT_EQ(a.lat_tag, "Exif.GPSInfo.GPSLatitude");
  const PhotoMetadata b = ReadPhotoMetadata(dir + "/b.jpg");
  EXPECT_EQ(b.lat_tag, "Xmp.drone-dji.GpsLatitude");
  EXPECT_EQ(b.lon_tag, "Xmp.drone-dji.GpsLongtitude");
  EXPECT_DOUBLE_EQ(*b.lon_deg, 113.9);
  const PhotoImport r = ImportPhotos(dir, dir + "/queries.csv", {});
  ASSERT_EQ(r.rows.size(), 2u);
  EXPECT_EQ(r.position_from_exif, 1);
  EXPECT_EQ(r.position_from_xmp, 1);
  EXPECT_LT((r.rows[0].ecef_from_cam->translation -
             GeodeticToEcef({-(46 + 30 / 60.0 + 36 / 3600.0), -6.6, -432.1}))
                .norm(),
            1e-6);
  EXPECT_LT((r.rows[1].ecef_from_cam->translation - GeodeticToEcef({22.5, 113.9, 105.25})).norm(),
            1e-6);
}

TEST(Photos, FocalLengthFallbacks) {
  REQUIRE_EXIV2();
  const std::string dir = test::MakeTempDir("photos-focal");
  const auto pose = DjiTags(46.5, 6.6, 500, 0, -90, 0);
  // EXIF focal length in mm with the focal-plane resolution: 8.8 mm on a 13.2 mm wide sensor.
  WriteJpeg(dir + "/a.jpg", 64, 48);
  Exiv2(dir + "/a.jpg", Concat(pose, {"set Exif.Photo.FocalLength Rational 88/10",
                                      "set Exif.Photo.FocalPlaneXResolution Rational 6400/132",
                                      "set Exif.Photo.FocalPlaneResolutionUnit Short 3",
                                      "set Exif.Photo.FocalLengthIn35mmFilm Short 99"}));
  // Only the 35 mm equivalent: 24 mm -> 36 mm across the long side (a portrait image too).
  WriteJpeg(dir + "/b.jpg", 64, 48);
  Exiv2(dir + "/b.jpg", Concat(pose, {"set Exif.Photo.FocalLengthIn35mmFilm Short 24"}));
  WriteJpeg(dir + "/c.jpg", 48, 64);
  Exiv2(dir + "/c.jpg", Concat(pose, {"set Exif.Photo.FocalLengthIn35mmFilm Short 24"}));
  // DJI's calibrated focal length (pixels) wins over EXIF.
  WriteJpeg(dir + "/d.jpg", 64, 48);
  Exiv2(dir + "/d.jpg", Concat(pose, {"set Xmp.drone-dji.CalibratedFocalLength XmpText 55.5",
                                      "set Exif.Photo.FocalLengthIn35mmFilm Short 24"}));
  const PhotoImport r = ImportPhotos(dir, dir + "/queries.csv", {});
  ASSERT_EQ(r.rows.size(), 4u);
  EXPECT_NEAR(r.rows[0].camera.fx, 8.8 * 64 / 13.2, 1e-9);
  EXPECT_NEAR(r.rows[1].camera.fx, 24.0 * 64 / 36, 1e-9);
  EXPECT_NEAR(r.rows[2].camera.fx, 24.0 * 64 / 36, 1e-9);
  EXPECT_EQ(r.rows[2].camera.width, 48);
  EXPECT_EQ(r.rows[2].camera.height, 64);
  EXPECT_NEAR(r.rows[3].camera.fx, 55.5, 1e-12);
  for (const QueryRow& q : r.rows) {
    EXPECT_EQ(q.camera.fx, q.camera.fy);
    EXPECT_EQ(q.camera.cx, q.camera.width / 2.0);
    EXPECT_EQ(q.camera.cy, q.camera.height / 2.0);
  }

  // No focal length at all: an error naming the file, unless --focal / --hfov give one.
  const std::string bare = test::MakeTempDir("photos-nofocal");
  WriteJpeg(bare + "/x.jpg", 64, 48);
  Exiv2(bare + "/x.jpg", pose);
  const std::string e = ErrorOf([&] { ImportPhotos(bare, bare + "/queries.csv", {}); });
  EXPECT_NE(e.find("x.jpg"), std::string::npos) << e;
  EXPECT_NE(e.find("FocalLengthIn35mmFilm"), std::string::npos) << e;
  PhotoImportOptions o;
  o.fallback_hfov_deg = 90;
  EXPECT_NEAR(ImportPhotos(bare, bare + "/queries.csv", o).rows.at(0).camera.fx, 32, 1e-9);
}

TEST(Photos, WithoutGpsUnposedOrRefusedWithRequirePose) {
  REQUIRE_EXIV2();
  const std::string dir = test::MakeTempDir("photos-nogps");
  const std::vector<std::string> gimbal = {"set Xmp.drone-dji.GimbalYawDegree XmpText +30.0",
                                           "set Xmp.drone-dji.GimbalPitchDegree XmpText -60.0",
                                           "set Xmp.drone-dji.GimbalRollDegree XmpText +0.0",
                                           "set Xmp.drone-dji.CalibratedFocalLength XmpText 50"};
  WriteJpeg(dir + "/a_posed.jpg");
  Exiv2(dir + "/a_posed.jpg", Concat(DjiTags(46.5, 6.6, 500, 0, -90, 0),
                                     {"set Xmp.drone-dji.CalibratedFocalLength XmpText 50"}));
  WriteJpeg(dir + "/b_nogps.jpg");
  Exiv2(dir + "/b_nogps.jpg", gimbal);
  const PhotoImport r = ImportPhotos(dir, dir + "/queries.csv", {});
  ASSERT_EQ(r.rows.size(), 2u);
  EXPECT_TRUE(r.rows[0].ecef_from_cam);
  EXPECT_FALSE(r.rows[1].ecef_from_cam);
  ASSERT_EQ(r.unposed.size(), 1u);
  EXPECT_NE(r.unposed[0].find("b_nogps.jpg"), std::string::npos) << r.unposed[0];
  EXPECT_NE(r.unposed[0].find("Xmp.drone-dji.GpsLatitude"), std::string::npos) << r.unposed[0];
  EXPECT_NE(r.unposed[0].find("Exif.GPSInfo.GPSLatitude"), std::string::npos) << r.unposed[0];

  // The queries.csv holds the unposed row (empty pose columns) and reads back.
  const std::string out = dir + "/queries.csv";
  ASSERT_EQ(test::CommandError(&AddDataCommands, {"import-queries", "--photos", dir}), "");
  const auto back = ReadQueriesCsv(out);
  ASSERT_EQ(back.size(), 2u);
  EXPECT_TRUE(back[0].ecef_from_cam);
  EXPECT_FALSE(back[1].ecef_from_cam);

  // --require-pose refuses, naming the file and the tag.
  PhotoImportOptions o;
  o.require_pose = true;
  std::string e = ErrorOf([&] { ImportPhotos(dir, out, o); });
  EXPECT_NE(e.find("b_nogps.jpg"), std::string::npos) << e;
  EXPECT_NE(e.find("Xmp.drone-dji.GpsLatitude"), std::string::npos) << e;
  e = test::CommandError(&AddDataCommands, {"import-queries", "--photos", dir, "--require-pose"});
  EXPECT_NE(e.find("b_nogps.jpg"), std::string::npos) << e;
  EXPECT_NE(e.find("--require-pose"), std::string::npos) << e;

  // DJI's 0, 0 "no fix" position and an aircraft attitude without the gimbal's are unposed too.
  const std::string d2 = test::MakeTempDir("photos-nofix");
  WriteJpeg(d2 + "/nofix.jpg");
  Exiv2(d2 + "/nofix.jpg", Concat(DjiTags(0, 0, 0, 0, -90, 0),
                                  {"set Xmp.drone-dji.CalibratedFocalLength XmpText 50"}));
  WriteJpeg(d2 + "/nogimbal.jpg");
  Exiv2(d2 + "/nogimbal.jpg", {"set Xmp.drone-dji.GpsLatitude XmpText +46.5",
                               "set Xmp.drone-dji.GpsLongitude XmpText +6.6",
                               "set Xmp.drone-dji.AbsoluteAltitude XmpText +500",
                               "set Xmp.drone-dji.FlightYawDegree XmpText +10",
                               "set Xmp.drone-dji.FlightPitchDegree XmpText +0",
                               "set Xmp.drone-dji.FlightRollDegree XmpText +0",
                               "set Xmp.drone-dji.CalibratedFocalLength XmpText 50"});
  const PhotoImport r2 = ImportPhotos(d2, d2 + "/queries.csv", {});
  ASSERT_EQ(r2.unposed.size(), 2u);
  EXPECT_NE(r2.unposed[0].find("nofix.jpg"), std::string::npos) << r2.unposed[0];
  EXPECT_NE(r2.unposed[0].find("no GPS fix"), std::string::npos) << r2.unposed[0];
  EXPECT_NE(r2.unposed[1].find("nogimbal.jpg"), std::string::npos) << r2.unposed[1];
  EXPECT_NE(r2.unposed[1].find("Xmp.drone-dji.GimbalYawDegree"), std::string::npos)
      << r2.unposed[1];
  EXPECT_NE(r2.unposed[1].find("aircraft"), std::string::npos) << r2.unposed[1];
}

TEST(Photos, CorruptJpegNamesTheFile) {
  const std::string dir = test::MakeTempDir("photos-corrupt");
  std::ofstream(dir + "/garbage.jpg", std::ios::binary) << "this is not a JPEG at all";
  std::string e = ErrorOf([&] { ReadPhotoMetadata(dir + "/garbage.jpg"); });
  EXPECT_NE(e.find("garbage.jpg"), std::string::npos) << e;
  EXPECT_NE(e.find("not a readable JPEG"), std::string::npos) << e;
  // Through the import, too.
  e = ErrorOf([&] { ImportPhotos(dir, dir + "/queries.csv", {}); });
  EXPECT_NE(e.find("garbage.jpg"), std::string::npos) << e;

  // A copy cut short (the header survives, the end-of-image marker does not).
  const std::string whole = dir + "/whole/w.jpg";
  fs::create_directories(dir + "/whole");
  cv::Mat noise(240, 320, CV_8UC3);
  cv::randu(noise, 0, 255);
  ASSERT_TRUE(cv::imwrite(whole, noise));
  const std::string bytes = ReadFileToString(whole);
  std::ofstream(dir + "/cut.jpg", std::ios::binary) << bytes.substr(0, bytes.size() / 2);
  e = ErrorOf([&] { ReadPhotoMetadata(dir + "/cut.jpg"); });
  EXPECT_NE(e.find("cut.jpg"), std::string::npos) << e;
  EXPECT_NE(e.find("truncated"), std::string::npos) << e;
  EXPECT_EQ(ReadPhotoMetadata(whole).width, 320);

  // A PNG named .jpg.
  ASSERT_TRUE(cv::imwrite(dir + "/whole/p.png", noise));
  fs::copy_file(dir + "/whole/p.png", dir + "/png.jpg");
  e = ErrorOf([&] { ReadPhotoMetadata(dir + "/png.jpg"); });
  EXPECT_NE(e.find("png.jpg"), std::string::npos) << e;
  EXPECT_NE(e.find("not a JPEG"), std::string::npos) << e;
}

TEST(Photos, ContradictoryMetadataNamesFileAndTag) {
  REQUIRE_EXIV2();
  struct Case {
    std::vector<std::string> tags;
    std::string tag;  // expected in the message
  };
  const std::vector<Case> cases = {
      {DjiTags(95, 6.6, 500, 0, -90, 0), "Xmp.drone-dji.GpsLatitude"},
      {DjiTags(46.5, 186.6, 500, 0, -90, 0), "Xmp.drone-dji.GpsLongitude"},
      {DjiTags(46.5, 6.6, 500, 0, -100, 0), "Xmp.drone-dji.GimbalPitchDegree"},
      {Concat(DjiTags(46.5, 6.6, 500, 0, -90, 0),
              {"set Xmp.drone-dji.GimbalYawDegree XmpText nan"}),
       "Xmp.drone-dji.GimbalYawDegree"},
      {Concat(DjiTags(46.5, 6.6, 500, 0, -90, 0),
              {"set Xmp.drone-dji.AbsoluteAltitude XmpText 12m"}),
       "Xmp.drone-dji.AbsoluteAltitude"},
      {Concat(DjiTags(46.5, 6.6, 500, 0, -90, 0),
              {"set Xmp.drone-dji.CalibratedFocalLength XmpText -3"}),
       "Xmp.drone-dji.CalibratedFocalLength"},
      {Concat(DjiTags(46.5, 6.6, 500, 0, -90, 0),
              {"set Xmp.drone-dji.CalibratedFocalLength XmpText 50",
               "set Xmp.drone-dji.CalibratedOpticalCenterX XmpText 640"}),
       "Xmp.drone-dji.CalibratedOpticalCenterX"},
      {{"set Exif.GPSInfo.GPSLatitude Rational 46/1 75/1 0/1",
        "set Exif.GPSInfo.GPSLatitudeRef Ascii N"},
       "Exif.GPSInfo.GPSLatitude"},
      {{"set Exif.GPSInfo.GPSLatitude Rational 46/1 30/1 0/1",
        "set Exif.GPSInfo.GPSLatitudeRef Ascii Q"},
       "Exif.GPSInfo.GPSLatitudeRef"},
      {{"set Exif.Photo.PixelXDimension Long 4000"}, "Exif.Photo.PixelXDimension"},
      {{"set Exif.Image.Orientation Short 6"}, "Exif.Image.Orientation"},
  };
  const std::string dir = test::MakeTempDir("photos-bad");
  for (size_t i = 0; i < cases.size(); ++i) {
    const std::string photo = dir + "/bad" + std::to_string(i) + ".jpg";
    WriteJpeg(photo);
    Exiv2(photo, cases[i].tags);
    const std::string e = ErrorOf([&] { ReadPhotoMetadata(photo); });
    EXPECT_NE(e.find(photo), std::string::npos) << i << ": " << e;
    EXPECT_NE(e.find(cases[i].tag), std::string::npos) << i << ": " << e;
  }
}

TEST(Photos, SortedOrderDuplicateNamesAndOutputFolder) {
  REQUIRE_EXIV2();
  const std::string dir = test::MakeTempDir("photos-order");
  const auto tags = Concat(DjiTags(46.5, 6.6, 500, 0, -90, 0),
                           {"set Xmp.drone-dji.CalibratedFocalLength XmpText 50"});
  for (const char* name : {"c.JPG", "a.jpeg", "sub/b.jpg", ".hidden/z.jpg"}) {
    WriteJpeg(dir + "/" + name);
    Exiv2(dir + "/" + name, tags);
  }
  std::ofstream(dir + "/notes.txt") << "not a photo\n";
  const PhotoImport r = ImportPhotos(dir, dir + "/queries.csv", {});
  ASSERT_EQ(r.rows.size(), 3u);
  EXPECT_EQ(r.rows[0].image, "a.jpeg");
  EXPECT_EQ(r.rows[1].image, "c.JPG");
  EXPECT_EQ(r.rows[2].image, "sub/b.jpg");
  EXPECT_EQ(r.rows[2].id, "b");

  // Two photos with one name (query ids are file stems).
  WriteJpeg(dir + "/sub2/a.jpg");
  Exiv2(dir + "/sub2/a.jpg", tags);
  std::string e = ErrorOf([&] { ImportPhotos(dir, dir + "/queries.csv", {}); });
  EXPECT_NE(e.find("same name"), std::string::npos) << e;
  EXPECT_NE(e.find("a.jpeg"), std::string::npos) << e;
  EXPECT_NE(e.find("sub2/a.jpg"), std::string::npos) << e;
  fs::remove_all(dir + "/sub2");

  // The queries.csv's folder must hold the photos (manifest paths stay inside it).
  const std::string elsewhere = test::MakeTempDir("photos-elsewhere");
  e = ErrorOf([&] { ImportPhotos(dir, elsewhere + "/queries.csv", {}); });
  EXPECT_NE(e.find("outside"), std::string::npos) << e;
  // A queries.csv in a parent folder is fine: the paths get the sub-folder.
  EXPECT_EQ(ImportPhotos(dir + "/sub", dir + "/queries.csv", {}).rows.at(0).image, "sub/b.jpg");
}

TEST(Photos, VerticalOffsetAndGeoid) {
  REQUIRE_EXIV2();
  const std::string dir = test::MakeTempDir("photos-height");
  WriteJpeg(dir + "/a.jpg");
  Exiv2(dir + "/a.jpg", Concat(DjiTags(46.5, 6.6, 500, 0, -90, 0),
                               {"set Xmp.drone-dji.CalibratedFocalLength XmpText 50"}));
  const auto height = [&](const PhotoImportOptions& o) {
    return EcefToGeodetic(
               ImportPhotos(dir, dir + "/queries.csv", o).rows.at(0).ecef_from_cam->translation)
        .h_m;
  };
  EXPECT_NEAR(height({}), 500, 1e-6);
  PhotoImportOptions o;
  o.vertical_offset_m = -47.25;
  EXPECT_NEAR(height(o), 452.75, 1e-6);
  // Through the command.
  ASSERT_EQ(test::CommandError(&AddDataCommands,
                               {"import-queries", "--photos", dir, "--vertical-offset", "12.5"}),
            "");
  EXPECT_NEAR(
      EcefToGeodetic(ReadQueriesCsv(dir + "/queries.csv").at(0).ecef_from_cam->translation).h_m,
      512.5, 1e-6);

  // A missing geoid grid is refused by name.
  o.geoid_file = dir + "/egm96-5.pgm";
  std::string e = ErrorOf([&] { height(o); });
  EXPECT_NE(e.find("egm96-5.pgm"), std::string::npos) << e;
  EXPECT_NE(e.find("does not exist"), std::string::npos) << e;
  // A geoid grid in GeographicLib's format (PGM, 16-bit, offset and scale in comments) with a
  // constant undulation N = -108 + 0.003 * 50000 = 42 m: h_ell = h + N, then the offset.
  {
    const int w = 8, h = 5;  // 45 deg spacing, poles included
    std::ofstream pgm(o.geoid_file, std::ios::binary);
    pgm << "P5\n# Offset -108\n# Scale 0.003\n" << w << " " << h << "\n65535\n";
    for (int i = 0; i < w * h; ++i)
      pgm << static_cast<char>(50000 >> 8) << static_cast<char>(50000 & 255);
  }
  EXPECT_NEAR(height(o), 500 + 42 - 47.25, 1e-6);
  std::ofstream(dir + "/broken.pgm") << "P2\n";
  o.geoid_file = dir + "/broken.pgm";
  e = ErrorOf([&] { height(o); });
  EXPECT_NE(e.find("broken.pgm"), std::string::npos) << e;
}

}  // namespace
}  // namespace rim
