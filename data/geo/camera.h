// Pinhole cameras (no distortion), OpenCV axes: x right, y down, z forward (DESIGN.md "Frames").
//
// Pixel convention: pixel (col i, row j) covers [i, i+1) x [j, j+1) in image coordinates and its
// centre is at (i + 0.5, j + 0.5). A centred principal point is therefore (width / 2, height / 2).
// The renderer casts one ray through each pixel centre; Project() returns continuous image
// coordinates in the same convention (pixel index = floor).
#pragma once

#include <Eigen/Core>

namespace rim {

struct PinholeCamera {
  int width = 0;
  int height = 0;
  double fx = 0, fy = 0;  // focal lengths in pixels
  double cx = 0, cy = 0;  // principal point in image coordinates (see the pixel convention above)

  // Square pixels, centred principal point, focal length in pixels.
  static PinholeCamera FromFocal(int width, int height, double focal_px);
  // Horizontal field of view in degrees (f = W / (2 tan(hfov / 2))).
  static PinholeCamera FromHorizontalFov(int width, int height, double hfov_deg);
  // Vertical field of view in degrees (f = H / (2 tan(vfov / 2))).
  static PinholeCamera FromVerticalFov(int width, int height, double vfov_deg);
  // Physical focal length and sensor width in millimetres (f_px = f_mm * W / sensor_width_mm).
  static PinholeCamera FromFocalMm(int width, int height, double focal_mm, double sensor_width_mm);

  // Throws rim::Error unless the sizes and focal lengths are positive and everything is finite.
  void Check() const;

  Eigen::Matrix3d K() const;
  double HorizontalFovDeg() const;
  // The same camera for an image resized to (new_width, new_height).
  PinholeCamera Scaled(int new_width, int new_height) const;

  // Camera-frame point -> image coordinates; the point must be in front (z > 0).
  Eigen::Vector2d Project(const Eigen::Vector3d& p_in_cam) const {
    return {fx * p_in_cam.x() / p_in_cam.z() + cx, fy * p_in_cam.y() / p_in_cam.z() + cy};
  }
  // Image coordinates -> ray direction in the camera frame with z = 1 (so depth scales it).
  Eigen::Vector3d Unproject(const Eigen::Vector2d& uv) const {
    return {(uv.x() - cx) / fx, (uv.y() - cy) / fy, 1.0};
  }
  // Ray (z = 1) through the centre of pixel (col, row).
  Eigen::Vector3d PixelRay(int col, int row) const { return Unproject({col + 0.5, row + 0.5}); }
};

}  // namespace rim
