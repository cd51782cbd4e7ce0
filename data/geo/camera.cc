#include "data/geo/camera.h"

#include <cmath>

#include "data/core/check.h"

namespace rim {

PinholeCamera PinholeCamera::FromFocal(int width, int height, double focal_px) {
  PinholeCamera c;
  c.width = width;
  c.height = height;
  c.fx = c.fy = focal_px;
  c.cx = width / 2.0;
  c.cy = height / 2.0;
  c.Check();
  return c;
}

PinholeCamera PinholeCamera::FromHorizontalFov(int width, int height, double hfov_deg) {
  RIM_CHECK(hfov_deg > 0 && hfov_deg < 180)
      << "horizontal field of view must be in (0, 180) degrees, got " << hfov_deg;
  return FromFocal(width, height, width / (2.0 * std::tan(hfov_deg * M_PI / 360.0)));
}

PinholeCamera PinholeCamera::FromVerticalFov(int width, int height, double vfov_deg) {
  RIM_CHECK(vfov_deg > 0 && vfov_deg < 180)
      << "vertical field of view must be in (0, 180) degrees, got " << vfov_deg;
  return FromFocal(width, height, height / (2.0 * std::tan(vfov_deg * M_PI / 360.0)));
}

PinholeCamera PinholeCamera::FromFocalMm(int width, int height, double focal_mm,
                                         double sensor_width_mm) {
  RIM_CHECK(focal_mm > 0 && sensor_width_mm > 0)
      << "focal length and sensor width must be positive, got " << focal_mm << " mm and "
      << sensor_width_mm << " mm";
  return FromFocal(width, height, focal_mm * width / sensor_width_mm);
}

void PinholeCamera::Check() const {
  RIM_CHECK(width > 0 && height > 0)
      << "camera size must be positive, got " << width << "x" << height;
  RIM_CHECK(std::isfinite(fx) && std::isfinite(fy) && fx > 0 && fy > 0)
      << "focal lengths must be positive and finite, got fx=" << fx << " fy=" << fy;
  RIM_CHECK(std::isfinite(cx) && std::isfinite(cy))
      << "principal point must be finite, got (" << cx << ", " << cy << ")";
}

Eigen::Matrix3d PinholeCamera::K() const {
  Eigen::Matrix3d k;
  k << fx, 0, cx, 0, fy, cy, 0, 0, 1;
  return k;
}

double PinholeCamera::HorizontalFovDeg() const {
  return 2.0 * std::atan(width / (2.0 * fx)) * 180.0 / M_PI;
}

PinholeCamera PinholeCamera::Scaled(int new_width, int new_height) const {
  PinholeCamera c = *this;
  const double sx = static_cast<double>(new_width) / width,
               sy = static_cast<double>(new_height) / height;
  c.width = new_width;
  c.height = new_height;
  c.fx *= sx;
  c.cx *= sx;
  c.fy *= sy;
  c.cy *= sy;
  return c;
}

}  // namespace rim
