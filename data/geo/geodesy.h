// WGS84 geodesy through GeographicLib, in double precision: geodetic (latitude, longitude in
// degrees, ellipsoidal height in metres) <-> ECEF (metres) <-> a local East-North-Up frame.
//
// An area (DESIGN.md "Frames") is a local ENU frame at an origin: float32 data (mesh vertices,
// coordinate maps) are stored relative to the origin, the origin itself in double. The map
// ecef = origin_ecef + R_ecef_from_enu * enu is rigid, so area_from_ecef() is a Rigid3d.
#pragma once

#include <Eigen/Core>

#include "data/geo/rigid3.h"

namespace rim {

struct Geodetic {
  double lat_deg = 0;  // latitude, degrees north
  double lon_deg = 0;  // longitude, degrees east
  double h_m = 0;      // height above the WGS84 ellipsoid, metres
};

Eigen::Vector3d GeodeticToEcef(const Geodetic& g);
Geodetic EcefToGeodetic(const Eigen::Vector3d& x_in_ecef);

// Rotation from the ENU frame at (lat, lon) to ECEF: columns are East, North, Up in ECEF.
Eigen::Matrix3d EcefFromEnuRotation(double lat_deg, double lon_deg);

// A local tangent-plane (ENU) frame at a fixed origin.
class EnuFrame {
 public:
  EnuFrame() : EnuFrame(Geodetic{}) {}
  explicit EnuFrame(const Geodetic& origin);
  // The frame whose origin is the ECEF point `origin_ecef` (its geodetic point is computed).
  static EnuFrame FromEcef(const Eigen::Vector3d& origin_ecef);

  const Geodetic& origin() const { return origin_; }
  const Eigen::Vector3d& origin_ecef() const { return origin_ecef_; }
  const Eigen::Matrix3d& ecef_from_enu_rotation() const { return r_ecef_from_enu_; }

  Eigen::Vector3d EnuToEcef(const Eigen::Vector3d& x_in_enu) const;
  Eigen::Vector3d EcefToEnu(const Eigen::Vector3d& x_in_ecef) const;
  Geodetic EnuToGeodetic(const Eigen::Vector3d& x_in_enu) const;
  Eigen::Vector3d GeodeticToEnu(const Geodetic& g) const;

  // ECEF coordinates relative to the origin (Eq. (2) of the RIM paper: M - O_area) from ENU.
  Eigen::Vector3d EnuToEcefOffset(const Eigen::Vector3d& x_in_enu) const {
    return r_ecef_from_enu_ * x_in_enu;
  }

  Rigid3d ecef_from_enu() const { return Rigid3d(r_ecef_from_enu_, origin_ecef_); }
  Rigid3d enu_from_ecef() const { return ecef_from_enu().Inverse(); }

 private:
  Geodetic origin_;
  Eigen::Vector3d origin_ecef_;
  Eigen::Matrix3d r_ecef_from_enu_;
};

}  // namespace rim
