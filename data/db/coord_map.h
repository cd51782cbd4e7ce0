// Compact pixel-aligned coordinate maps (the M_i^ecef of Eq. (1)-(2) in the RIM paper).
//
// The paper stores three float32 ECEF values per pixel (12 bytes). We store the z-depth quantised
// to 24 bits plus, once per file, the camera (intrinsics, ECEF pose, area origin) in double; the
// 3D point of pixel (i, j) is reconstructed as
//     X_ecef = C + depth * R K^-1 [i + 0.5, j + 0.5, 1]^T,    returned relative to the origin.
// The quantisation step (default 1 mm) bounds the reconstruction error by step / 2 * |K^-1 x|
// (< 1 mm for fields of view below 120 degrees), far inside the 1 cm requirement.
//
// File ".rcm" (little-endian):
//   "RIMCMAP1" | uint32 width, height | float64 fx, fy, cx, cy | float64 qw, qx, qy, qz, tx, ty, tz
//   (ecef_from_cam) | float64 origin x, y, z (ECEF) | float64 depth_min, depth_step | int64
//   num_valid | uint64 payload bytes | zlib(payload)
// payload: q(i, j) = 0 for invalid pixels, else 1 + round((depth - depth_min) / depth_step) < 2^24;
// each row is delta-coded (q - q_left mod 2^24) and split into three byte planes (high, mid, low)
// before deflate, which takes smooth depth to well under 3 bytes per pixel.
// Reading one pixel's point needs this file only (never the whole database).
#pragma once

#include <Eigen/Core>

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "data/geo/camera.h"
#include "data/geo/rigid3.h"

namespace rim {

class CoordinateMap {
 public:
  CoordinateMap() = default;
  // From a rendered depth buffer (NaN = invalid) of a camera with pose ecef_from_cam.
  static CoordinateMap FromDepth(const PinholeCamera& camera, const Rigid3d& ecef_from_cam,
                                 const Eigen::Vector3d& origin_ecef,
                                 const std::vector<float>& depth, double depth_step_m = 1e-3);
  static CoordinateMap Read(const std::string& path);
  // Reads only the header (camera, pose, origin, counts): for resuming and manifests. Both readers
  // range-check every header value (size <= 16384 per side, finite positive intrinsics, unit
  // quaternion, finite pose and origin, depth step in (0, 1 m], num_valid <= width * height, a
  // payload size that matches the file and can hold the announced size) before allocating.
  static CoordinateMap ReadHeader(const std::string& path);
  // The reader on bytes already in memory (`name` for the messages): the same checks as Read.
  static CoordinateMap Decode(const std::string& bytes, const std::string& name);
  void Write(const std::string& path) const;  // atomic
  std::string Encode() const;

  int width() const { return camera_.width; }
  int height() const { return camera_.height; }
  const PinholeCamera& camera() const { return camera_; }
  const Rigid3d& ecef_from_cam() const { return ecef_from_cam_; }
  const Eigen::Vector3d& origin_ecef() const { return origin_ecef_; }
  int64_t num_valid() const { return num_valid_; }
  double depth_step() const { return depth_step_; }

  bool valid(int col, int row) const { return q_[Index(col, row)] != 0; }
  double Depth(int col, int row) const;  // NaN when invalid
  // The point seen by pixel (col, row), ECEF relative to the area origin; nullopt when invalid.
  std::optional<Eigen::Vector3d> PointAtPixel(int col, int row) const;
  // The point at continuous image coordinates (u, v) (pixel centres at i + 0.5): bilinear over the
  // four surrounding pixel centres when all are valid, else the nearest valid one of the four;
  // nullopt when none is valid or (u, v) is outside the image.
  std::optional<Eigen::Vector3d> Sample(double u, double v) const;

 private:
  size_t Index(int col, int row) const { return static_cast<size_t>(row) * camera_.width + col; }
  // bytes: the whole file, or (header_only) at least its header; file_size: the file's size.
  static CoordinateMap Parse(const std::string& bytes, uint64_t file_size, const std::string& path,
                             bool header_only);

  PinholeCamera camera_;
  Rigid3d ecef_from_cam_;
  Eigen::Vector3d origin_ecef_ = Eigen::Vector3d::Zero();
  double depth_min_ = 0;
  double depth_step_ = 1e-3;
  int64_t num_valid_ = 0;
  std::vector<uint32_t> q_;  // quantised depth, 0 = invalid
};

}  // namespace rim
