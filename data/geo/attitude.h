// Camera attitude as yaw/pitch/roll (DESIGN.md "Attitude"): Cesium's heading/pitch/roll in the
// local ENU frame at the camera position.
//
//   direction (camera +z) = (sin(yaw) cos(pitch), cos(yaw) cos(pitch), sin(pitch))   in ENU
//   right     (camera +x) = cos(roll) r0 - sin(roll) u0,  r0 = (cos(yaw), -sin(yaw), 0)
//   up        (camera -y) = sin(roll) r0 + cos(roll) u0,  u0 = r0 x direction
//   R_enu_from_cam = [right | -up | direction]
//
// yaw (heading) is clockwise from north, pitch is positive up (-90 deg looks straight down),
// roll is about the optical axis; positive roll banks right (the right edge of the image moves
// down in the world). Examples: yaw 0, pitch -90 -> camera x = East, y = South, z = Down;
// yaw 0, pitch 0 -> x = East, y = Down, z = North; yaw 90, pitch 0 -> z = East.
//
// At pitch = +-90 deg yaw and roll are not separable; YawPitchRollFromEnu() then returns roll 0
// and puts the whole rotation about the vertical into yaw.
#pragma once

#include <Eigen/Core>

#include "data/geo/geodesy.h"
#include "data/geo/rigid3.h"

namespace rim {

struct YawPitchRoll {
  double yaw_deg = 0;
  double pitch_deg = 0;
  double roll_deg = 0;
};

Eigen::Matrix3d EnuFromCamRotation(const YawPitchRoll& ypr);
// Inverse of EnuFromCamRotation for a rotation matrix; yaw and roll in (-180, 180].
YawPitchRoll YawPitchRollFromEnu(const Eigen::Matrix3d& r_enu_from_cam);

// A camera placed at a geodetic point with an attitude in the ENU frame at that point
// (GeographicLib's rotation gives ECEF): returns world_from_cam with world = ECEF.
Rigid3d EcefFromCamPose(const Geodetic& position, const YawPitchRoll& ypr);
// The inverse: position (geodetic) and attitude in the ENU frame at the camera centre.
void GeodeticAttitudeFromPose(const Rigid3d& ecef_from_cam, Geodetic* position, YawPitchRoll* ypr);

// Camera pose in an area's local ENU frame (for the renderer): area_from_cam.
Rigid3d AreaFromCamPose(const EnuFrame& area, const Rigid3d& ecef_from_cam);

}  // namespace rim
