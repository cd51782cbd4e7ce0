#include "data/geo/geodesy.h"

#include <GeographicLib/Geocentric.hpp>

#include <cmath>

#include "data/core/check.h"

namespace rim {
namespace {

const GeographicLib::Geocentric& Wgs84() { return GeographicLib::Geocentric::WGS84(); }

void CheckGeodetic(const Geodetic& g) {
  RIM_CHECK(std::isfinite(g.lat_deg) && std::isfinite(g.lon_deg) && std::isfinite(g.h_m))
      << "geodetic point must be finite, got (" << g.lat_deg << ", " << g.lon_deg << ", " << g.h_m
      << ")";
  RIM_CHECK(std::abs(g.lat_deg) <= 90.0)
      << "latitude must be in [-90, 90] degrees, got " << g.lat_deg;
}

}  // namespace

Eigen::Vector3d GeodeticToEcef(const Geodetic& g) {
  CheckGeodetic(g);
  Eigen::Vector3d x;
  Wgs84().Forward(g.lat_deg, g.lon_deg, g.h_m, x.x(), x.y(), x.z());
  return x;
}

Geodetic EcefToGeodetic(const Eigen::Vector3d& x) {
  RIM_CHECK(x.allFinite()) << "ECEF point must be finite, got " << x.transpose();
  Geodetic g;
  Wgs84().Reverse(x.x(), x.y(), x.z(), g.lat_deg, g.lon_deg, g.h_m);
  return g;
}

Eigen::Matrix3d EcefFromEnuRotation(double lat_deg, double lon_deg) {
  const double kDeg = M_PI / 180.0;
  const double sp = std::sin(lat_deg * kDeg), cp = std::cos(lat_deg * kDeg);
  const double sl = std::sin(lon_deg * kDeg), cl = std::cos(lon_deg * kDeg);
  Eigen::Matrix3d r;
  r.col(0) << -sl, cl, 0;              // East
  r.col(1) << -sp * cl, -sp * sl, cp;  // North
  r.col(2) << cp * cl, cp * sl, sp;    // Up
  return r;
}

EnuFrame::EnuFrame(const Geodetic& origin) : origin_(origin) {
  origin_ecef_ = GeodeticToEcef(origin);
  r_ecef_from_enu_ = EcefFromEnuRotation(origin.lat_deg, origin.lon_deg);
}

EnuFrame EnuFrame::FromEcef(const Eigen::Vector3d& origin_ecef) {
  return EnuFrame(EcefToGeodetic(origin_ecef));
}

Eigen::Vector3d EnuFrame::EnuToEcef(const Eigen::Vector3d& x) const {
  return origin_ecef_ + r_ecef_from_enu_ * x;
}

Eigen::Vector3d EnuFrame::EcefToEnu(const Eigen::Vector3d& x) const {
  return r_ecef_from_enu_.transpose() * (x - origin_ecef_);
}

Geodetic EnuFrame::EnuToGeodetic(const Eigen::Vector3d& x) const {
  return EcefToGeodetic(EnuToEcef(x));
}

Eigen::Vector3d EnuFrame::GeodeticToEnu(const Geodetic& g) const {
  return EcefToEnu(GeodeticToEcef(g));
}

}  // namespace rim
