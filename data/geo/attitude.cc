#include "data/geo/attitude.h"

#include <cmath>

#include "data/core/check.h"

namespace rim {
namespace {
constexpr double kDeg = M_PI / 180.0;
}

Eigen::Matrix3d EnuFromCamRotation(const YawPitchRoll& ypr) {
  RIM_CHECK(std::isfinite(ypr.yaw_deg) && std::isfinite(ypr.pitch_deg) &&
            std::isfinite(ypr.roll_deg))
      << "yaw/pitch/roll must be finite, got " << ypr.yaw_deg << ", " << ypr.pitch_deg << ", "
      << ypr.roll_deg;
  const double h = ypr.yaw_deg * kDeg, p = ypr.pitch_deg * kDeg, r = ypr.roll_deg * kDeg;
  const Eigen::Vector3d dir(std::sin(h) * std::cos(p), std::cos(h) * std::cos(p), std::sin(p));
  const Eigen::Vector3d r0(std::cos(h), -std::sin(h), 0.0);
  const Eigen::Vector3d u0 = r0.cross(dir);
  const Eigen::Vector3d right = std::cos(r) * r0 - std::sin(r) * u0;
  const Eigen::Vector3d up = std::sin(r) * r0 + std::cos(r) * u0;
  Eigen::Matrix3d m;
  m.col(0) = right;
  m.col(1) = -up;
  m.col(2) = dir;
  return m;
}

YawPitchRoll YawPitchRollFromEnu(const Eigen::Matrix3d& m) {
  RIM_CHECK(m.allFinite() && std::abs(m.determinant() - 1.0) < 1e-6 &&
            (m.transpose() * m - Eigen::Matrix3d::Identity()).norm() < 1e-6)
      << "not a rotation matrix:\n"
      << m;
  const Eigen::Vector3d right = m.col(0), dir = m.col(2);
  YawPitchRoll ypr;
  const double horiz = std::hypot(dir.x(), dir.y());
  ypr.pitch_deg = std::atan2(dir.z(), horiz) / kDeg;
  if (horiz < 1e-12) {
    // Looking straight up or down: yaw from the right vector, roll 0.
    ypr.yaw_deg = std::atan2(-right.y(), right.x()) / kDeg;
    ypr.roll_deg = 0.0;
  } else {
    const double h = std::atan2(dir.x(), dir.y());
    const Eigen::Vector3d r0(std::cos(h), -std::sin(h), 0.0);
    const Eigen::Vector3d u0 = r0.cross(dir);
    ypr.yaw_deg = h / kDeg;
    ypr.roll_deg = std::atan2(-right.dot(u0), right.dot(r0)) / kDeg;
  }
  return ypr;
}

Rigid3d EcefFromCamPose(const Geodetic& position, const YawPitchRoll& ypr) {
  const Eigen::Matrix3d r =
      EcefFromEnuRotation(position.lat_deg, position.lon_deg) * EnuFromCamRotation(ypr);
  return Rigid3d(r, GeodeticToEcef(position));
}

void GeodeticAttitudeFromPose(const Rigid3d& ecef_from_cam, Geodetic* position, YawPitchRoll* ypr) {
  const Geodetic g = EcefToGeodetic(ecef_from_cam.translation);
  if (position) *position = g;
  if (ypr) {
    const Eigen::Matrix3d r_enu_from_cam =
        EcefFromEnuRotation(g.lat_deg, g.lon_deg).transpose() * ecef_from_cam.RotationMatrix();
    *ypr = YawPitchRollFromEnu(r_enu_from_cam);
  }
}

Rigid3d AreaFromCamPose(const EnuFrame& area, const Rigid3d& ecef_from_cam) {
  return area.enu_from_ecef() * ecef_from_cam;
}

}  // namespace rim
