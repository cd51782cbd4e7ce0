// Rigid transforms named by the frames they connect: `b_from_a` maps points in frame a to frame b.
//
//   Rigid3d cam_from_world = ...;
//   Eigen::Vector3d p_in_cam = cam_from_world * p_in_world;
//   Rigid3d world_from_cam = cam_from_world.Inverse();
//   Rigid3d cam_from_area = cam_from_world * world_from_area;   // composition reads right to left
//
// Double precision throughout (world is ECEF in metres, DESIGN.md "Frames").
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>

namespace rim {

struct Rigid3d {
  Eigen::Quaterniond rotation = Eigen::Quaterniond::Identity();  // unit quaternion
  Eigen::Vector3d translation = Eigen::Vector3d::Zero();

  Rigid3d() = default;
  Rigid3d(const Eigen::Quaterniond& q, const Eigen::Vector3d& t)
      : rotation(q.normalized()), translation(t) {}
  Rigid3d(const Eigen::Matrix3d& r, const Eigen::Vector3d& t)
      : rotation(Eigen::Quaterniond(r).normalized()), translation(t) {}

  Eigen::Matrix3d RotationMatrix() const { return rotation.toRotationMatrix(); }
  // [R | t] as a 3x4 matrix, and the homogeneous 4x4.
  Eigen::Matrix<double, 3, 4> Matrix3x4() const {
    Eigen::Matrix<double, 3, 4> m;
    m.leftCols<3>() = RotationMatrix();
    m.col(3) = translation;
    return m;
  }
  Eigen::Matrix4d Matrix4() const {
    Eigen::Matrix4d m = Eigen::Matrix4d::Identity();
    m.topRows<3>() = Matrix3x4();
    return m;
  }
  static Rigid3d FromMatrix4(const Eigen::Matrix4d& m) {
    return Rigid3d(Eigen::Matrix3d(m.topLeftCorner<3, 3>()),
                   Eigen::Vector3d(m.topRightCorner<3, 1>()));
  }

  Rigid3d Inverse() const {
    const Eigen::Quaterniond inv = rotation.conjugate();
    return Rigid3d(inv, -(inv * translation));
  }

  // (c_from_b * b_from_a) = c_from_a.
  Rigid3d operator*(const Rigid3d& b_from_a) const {
    return Rigid3d(rotation * b_from_a.rotation, rotation * b_from_a.translation + translation);
  }
  Eigen::Vector3d operator*(const Eigen::Vector3d& p) const { return rotation * p + translation; }
};

// Angle of the relative rotation between two orientations, in radians (in [0, pi]).
inline double RotationAngle(const Eigen::Quaterniond& a, const Eigen::Quaterniond& b) {
  return 2.0 * std::atan2((a.conjugate() * b).vec().norm(), std::abs((a.conjugate() * b).w()));
}

}  // namespace rim
