// Geodesy, poses, cameras and the yaw/pitch/roll convention against hand computations.
#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "data/core/check.h"
#include "data/geo/attitude.h"
#include "data/geo/camera.h"
#include "data/geo/geodesy.h"
#include "data/geo/rigid3.h"

namespace rim {
namespace {

constexpr double kA = 6378137.0;            // WGS84 semi-major axis
constexpr double kF = 1.0 / 298.257223563;  // WGS84 flattening
constexpr double kE2 = kF * (2.0 - kF);
constexpr double kDeg = M_PI / 180.0;

// Textbook closed form (Bowring's prime vertical radius) as an independent check.
Eigen::Vector3d HandEcef(double lat, double lon, double h) {
  const double sp = std::sin(lat * kDeg), cp = std::cos(lat * kDeg);
  const double n = kA / std::sqrt(1.0 - kE2 * sp * sp);
  return {(n + h) * cp * std::cos(lon * kDeg), (n + h) * cp * std::sin(lon * kDeg),
          (n * (1.0 - kE2) + h) * sp};
}

void ExpectVecNear(const Eigen::Vector3d& a, const Eigen::Vector3d& b, double tol) {
  EXPECT_LT((a - b).norm(), tol) << a.transpose() << " vs " << b.transpose();
}

TEST(Geodesy, KnownPoints) {
  ExpectVecNear(GeodeticToEcef({0, 0, 0}), {kA, 0, 0}, 1e-9);
  ExpectVecNear(GeodeticToEcef({0, 90, 0}), {0, kA, 0}, 1e-9);
  ExpectVecNear(GeodeticToEcef({90, 0, 0}), {0, 0, kA * (1 - kF)}, 1e-9);
  ExpectVecNear(GeodeticToEcef({46.5191, 6.5668, 400.0}), HandEcef(46.5191, 6.5668, 400.0), 1e-8);
  ExpectVecNear(GeodeticToEcef({-33.9, 151.2, -20.0}), HandEcef(-33.9, 151.2, -20.0), 1e-8);
}

// ECEF coordinates are ~6.4e6 m, where one double ulp is 0.93e-9 m: round trips through absolute
// ECEF are pinned to 5e-9 m (a few ulps); offsets from an origin (ENU <-> ECEF) to 1e-9 m.
constexpr double kEcefUlpTol = 5e-9;

TEST(Geodesy, RoundTripsWithinAFewUlps) {
  std::mt19937_64 rng(7);
  std::uniform_real_distribution<double> lat(-89.9, 89.9), lon(-180, 180), h(-100, 9000);
  for (int i = 0; i < 200; ++i) {
    const Geodetic g{lat(rng), lon(rng), h(rng)};
    const Eigen::Vector3d x = GeodeticToEcef(g);
    const Geodetic back = EcefToGeodetic(x);
    ExpectVecNear(GeodeticToEcef(back), x, kEcefUlpTol);
    EXPECT_NEAR(back.h_m, g.h_m, kEcefUlpTol);
    EXPECT_NEAR(back.lat_deg * kDeg, g.lat_deg * kDeg, 1e-12);
  }
}

TEST(Geodesy, EnuFrame) {
  const EnuFrame area(Geodetic{46.5191, 6.5668, 400.0});
  // The origin maps to zero, a point straight above to (0, 0, dh).
  ExpectVecNear(area.EcefToEnu(area.origin_ecef()), Eigen::Vector3d::Zero(), 1e-9);
  ExpectVecNear(area.GeodeticToEnu({46.5191, 6.5668, 650.0}), {0, 0, 250.0}, 1e-9);
  // North at the origin: a small latitude step moves along +y only (to first order).
  const Eigen::Vector3d n = area.GeodeticToEnu({46.5192, 6.5668, 400.0});
  EXPECT_GT(n.y(), 11.0);
  EXPECT_LT(std::abs(n.x()), 1e-9);
  // East: longitude step moves along +x.
  const Eigen::Vector3d e = area.GeodeticToEnu({46.5191, 6.5669, 400.0});
  EXPECT_GT(e.x(), 7.0);
  EXPECT_LT(std::abs(e.y()), 1e-3);
  // The rotation is orthonormal with det +1, up is the ellipsoid normal.
  const Eigen::Matrix3d r = area.ecef_from_enu_rotation();
  EXPECT_LT((r.transpose() * r - Eigen::Matrix3d::Identity()).norm(), 1e-15);
  EXPECT_NEAR(r.determinant(), 1.0, 1e-15);
  // Round trips.
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> u(-5000, 5000);
  for (int i = 0; i < 100; ++i) {
    const Eigen::Vector3d p(u(rng), u(rng), u(rng) / 10);
    ExpectVecNear(area.EcefToEnu(area.EnuToEcef(p)), p, 1e-9);
    ExpectVecNear(area.GeodeticToEnu(area.EnuToGeodetic(p)), p, kEcefUlpTol);
    ExpectVecNear(area.ecef_from_enu() * p, area.EnuToEcef(p), 1e-9);
    ExpectVecNear(area.EnuToEcefOffset(p) + area.origin_ecef(), area.EnuToEcef(p), 1e-9);
  }
  EXPECT_THROW(GeodeticToEcef({91, 0, 0}), Error);
  EXPECT_THROW(GeodeticToEcef({NAN, 0, 0}), Error);
}

TEST(Rigid3d, ComposeAndInverse) {
  const Rigid3d b_from_a(
      Eigen::Quaterniond(Eigen::AngleAxisd(0.3, Eigen::Vector3d(1, 2, 3).normalized())),
      {1, -2, 3});
  const Rigid3d c_from_b(Eigen::Quaterniond(Eigen::AngleAxisd(-1.1, Eigen::Vector3d(0, 1, 0))),
                         {10, 0, -5});
  const Eigen::Vector3d p(0.5, 7, -2);
  ExpectVecNear((c_from_b * b_from_a) * p, c_from_b * (b_from_a * p), 1e-12);
  ExpectVecNear(b_from_a.Inverse() * (b_from_a * p), p, 1e-12);
  ExpectVecNear((b_from_a * b_from_a.Inverse()).translation, Eigen::Vector3d::Zero(), 1e-12);
  EXPECT_LT(RotationAngle((b_from_a * b_from_a.Inverse()).rotation, Eigen::Quaterniond::Identity()),
            1e-12);
  const Rigid3d m = Rigid3d::FromMatrix4(b_from_a.Matrix4());
  ExpectVecNear(m * p, b_from_a * p, 1e-12);
  EXPECT_NEAR(RotationAngle(b_from_a.rotation, c_from_b.rotation * b_from_a.rotation), 1.1, 1e-12);
}

TEST(Camera, FromFocalAndFov) {
  const PinholeCamera c = PinholeCamera::FromHorizontalFov(640, 480, 90.0);
  EXPECT_NEAR(c.fx, 320.0, 1e-12);
  EXPECT_NEAR(c.fy, 320.0, 1e-12);
  EXPECT_EQ(c.cx, 320.0);
  EXPECT_EQ(c.cy, 240.0);
  EXPECT_NEAR(c.HorizontalFovDeg(), 90.0, 1e-12);
  EXPECT_NEAR(PinholeCamera::FromVerticalFov(640, 480, 60.0).fy, 240.0 / std::tan(M_PI / 6), 1e-12);
  EXPECT_NEAR(PinholeCamera::FromFocalMm(4000, 3000, 8.8, 13.2).fx, 4000 * 8.8 / 13.2, 1e-9);
  // Pixel centres: pixel (0, 0) has its centre at (0.5, 0.5).
  const Eigen::Vector3d ray = c.PixelRay(0, 0);
  EXPECT_NEAR(ray.x(), (0.5 - 320.0) / 320.0, 1e-15);
  EXPECT_EQ(ray.z(), 1.0);
  const Eigen::Vector2d uv = c.Project(3.7 * ray);
  EXPECT_NEAR(uv.x(), 0.5, 1e-12);
  EXPECT_NEAR(uv.y(), 0.5, 1e-12);
  const PinholeCamera half = c.Scaled(320, 240);
  EXPECT_NEAR(half.fx, 160.0, 1e-12);
  EXPECT_NEAR(half.cx, 160.0, 1e-12);
  EXPECT_THROW(PinholeCamera::FromFocal(0, 10, 5), Error);
  EXPECT_THROW(PinholeCamera::FromHorizontalFov(10, 10, 180), Error);
}

TEST(Attitude, CesiumExamples) {
  const Eigen::Vector3d E(1, 0, 0), N(0, 1, 0), U(0, 0, 1);
  // Nadir: x = East, y = South, z = Down.
  Eigen::Matrix3d r = EnuFromCamRotation({0, -90, 0});
  ExpectVecNear(r.col(0), E, 1e-15);
  ExpectVecNear(r.col(1), -N, 1e-15);
  ExpectVecNear(r.col(2), -U, 1e-15);
  // Horizontal, heading north: x = East, y = Down, z = North.
  r = EnuFromCamRotation({0, 0, 0});
  ExpectVecNear(r.col(0), E, 1e-15);
  ExpectVecNear(r.col(1), -U, 1e-15);
  ExpectVecNear(r.col(2), N, 1e-15);
  // Heading 90 (east, clockwise from north): z = East, x = South.
  r = EnuFromCamRotation({90, 0, 0});
  ExpectVecNear(r.col(2), E, 1e-15);
  ExpectVecNear(r.col(0), -N, 1e-15);
  // Pitch -75 facing north: forward tilted down by 75 degrees.
  r = EnuFromCamRotation({0, -75, 0});
  ExpectVecNear(r.col(2), {0, std::cos(75 * kDeg), -std::sin(75 * kDeg)}, 1e-15);
  // Roll 90 at pitch 0, heading north: the right vector points down, image-up points east.
  r = EnuFromCamRotation({0, 0, 90});
  ExpectVecNear(r.col(0), -U, 1e-15);
  ExpectVecNear(-r.col(1), E, 1e-15);
  ExpectVecNear(r.col(2), N, 1e-15);
  // Roll is a rotation about the optical axis only.
  const Eigen::Matrix3d a = EnuFromCamRotation({33, -50, 0}), b = EnuFromCamRotation({33, -50, 20});
  ExpectVecNear(a.col(2), b.col(2), 1e-15);
  EXPECT_NEAR(std::acos(a.col(0).dot(b.col(0))), 20 * kDeg, 1e-12);
}

TEST(Attitude, RoundTripsWithin1e9Radians) {
  std::mt19937_64 rng(11);
  std::uniform_real_distribution<double> yaw(-179.9, 179.9), pitch(-89.5, 89.5);
  for (int i = 0; i < 500; ++i) {
    const YawPitchRoll ypr{yaw(rng), pitch(rng), yaw(rng)};
    const Eigen::Matrix3d r = EnuFromCamRotation(ypr);
    EXPECT_LT((r.transpose() * r - Eigen::Matrix3d::Identity()).norm(), 1e-14);
    EXPECT_NEAR(r.determinant(), 1.0, 1e-14);
    const YawPitchRoll back = YawPitchRollFromEnu(r);
    EXPECT_NEAR(back.yaw_deg * kDeg, ypr.yaw_deg * kDeg, 1e-9);
    EXPECT_NEAR(back.pitch_deg * kDeg, ypr.pitch_deg * kDeg, 1e-9);
    EXPECT_NEAR(back.roll_deg * kDeg, ypr.roll_deg * kDeg, 1e-9);
  }
  // Nadir with yaw: the rotation about the vertical goes to yaw, roll is 0.
  const YawPitchRoll nadir = YawPitchRollFromEnu(EnuFromCamRotation({90, -90, 0}));
  EXPECT_NEAR(nadir.yaw_deg, 90, 1e-9);
  EXPECT_NEAR(nadir.roll_deg, 0, 1e-9);
  EXPECT_LT((EnuFromCamRotation(nadir) - EnuFromCamRotation({90, -90, 0})).norm(), 1e-12);
}

TEST(Attitude, EcefPoseRoundTrip) {
  const Geodetic where{46.52, 6.57, 612.5};
  const YawPitchRoll ypr{-120, -75, 3};
  const Rigid3d ecef_from_cam = EcefFromCamPose(where, ypr);
  ExpectVecNear(ecef_from_cam.translation, GeodeticToEcef(where), 1e-9);
  // Nadir camera at the point: its z axis is the downward ellipsoid normal.
  const Rigid3d nadir = EcefFromCamPose(where, {0, -90, 0});
  ExpectVecNear(nadir.RotationMatrix().col(2),
                -EcefFromEnuRotation(where.lat_deg, where.lon_deg).col(2), 1e-15);
  Geodetic g;
  YawPitchRoll back;
  GeodeticAttitudeFromPose(ecef_from_cam, &g, &back);
  EXPECT_NEAR(g.h_m, where.h_m, kEcefUlpTol);
  ExpectVecNear(GeodeticToEcef(g), GeodeticToEcef(where), kEcefUlpTol);
  EXPECT_NEAR(back.yaw_deg * kDeg, ypr.yaw_deg * kDeg, 1e-9);
  EXPECT_NEAR(back.pitch_deg * kDeg, ypr.pitch_deg * kDeg, 1e-9);
  EXPECT_NEAR(back.roll_deg * kDeg, ypr.roll_deg * kDeg, 1e-9);
  // In an area frame 1 km away, the point in front of the camera is consistent.
  const EnuFrame area(Geodetic{46.51, 6.56, 400});
  const Rigid3d area_from_cam = AreaFromCamPose(area, ecef_from_cam);
  const Eigen::Vector3d p_cam(3, -4, 250);
  ExpectVecNear(area.EnuToEcef(area_from_cam * p_cam), ecef_from_cam * p_cam, 1e-8);
}

}  // namespace
}  // namespace rim
