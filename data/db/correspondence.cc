#include "data/db/correspondence.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include "data/core/check.h"

namespace rim {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

// The A-camera point at depth d along the ray through (u, v), expressed in B's camera.
struct Warper {
  Warper(const ViewGeometry& a, const ViewGeometry& b) : a_(a), b_(b) {
    // cam_b_from_cam_a composed in double: the large ECEF translations cancel here once.
    b_from_a_ = b.ecef_from_cam.Inverse() * a.ecef_from_cam;
    r_ = b_from_a_.RotationMatrix();
  }
  // True (and uv_b, z_b set) when the point is visible in B.
  bool operator()(const Eigen::Vector2d& uv_a, double depth_a, const CorrespondenceOptions& o,
                  Eigen::Vector2d* uv_b, double* z_b) const {
    const Eigen::Vector3d p = r_ * (depth_a * a_.camera.Unproject(uv_a)) + b_from_a_.translation;
    if (!(p.z() > 0)) return false;
    const Eigen::Vector2d uv = b_.camera.Project(p);
    const double m = o.border_px;
    if (!(uv.x() >= m && uv.y() >= m && uv.x() <= b_.camera.width - m &&
          uv.y() <= b_.camera.height - m))
      return false;
    const double d = b_.InterpolatedDepth(uv.x(), uv.y(), o.edge_ratio);
    if (!std::isfinite(d) || std::abs(d - p.z()) > o.abs_tolerance_m + o.rel_tolerance * p.z())
      return false;
    *uv_b = uv;
    *z_b = p.z();
    return true;
  }
  const ViewGeometry& a_;
  const ViewGeometry& b_;
  Rigid3d b_from_a_;
  Eigen::Matrix3d r_;
};

template <typename OnMatch>
int64_t ForEachMatch(const ViewGeometry& a, const ViewGeometry& b, const CorrespondenceOptions& o,
                     OnMatch&& on_match) {
  a.Check();
  b.Check();
  o.Check();
  const Warper warp(a, b);
  int64_t valid = 0;
  Eigen::Vector2d uv_b;
  double z_b = 0;
  const int first = o.stride / 2;  // centre the sampling grid in each stride x stride cell
  for (int row = std::min(first, a.height() - 1); row < a.height(); row += o.stride) {
    for (int col = std::min(first, a.width() - 1); col < a.width(); col += o.stride) {
      const float d = a.Depth(col, row);
      if (!std::isfinite(d)) continue;
      ++valid;
      const Eigen::Vector2d uv_a(col + 0.5, row + 0.5);
      if (warp(uv_a, d, o, &uv_b, &z_b)) on_match(uv_a, uv_b, z_b);
    }
  }
  return valid;
}

}  // namespace

ViewGeometry ViewGeometry::FromCoordinateMap(const CoordinateMap& map) {
  ViewGeometry g;
  g.camera = map.camera();
  g.ecef_from_cam = map.ecef_from_cam();
  g.depth.resize(static_cast<size_t>(map.width()) * map.height());
  for (int r = 0; r < map.height(); ++r) {
    for (int c = 0; c < map.width(); ++c) {
      g.depth[static_cast<size_t>(r) * map.width() + c] = static_cast<float>(map.Depth(c, r));
    }
  }
  return g;
}

ViewGeometry ViewGeometry::FromCoordinateMap(const CoordinateMap& map, int width, int height) {
  RIM_CHECK(width > 0 && height > 0)
      << "resampled view size must be positive, got " << width << "x" << height;
  const ViewGeometry full = FromCoordinateMap(map);
  if (width == map.width() && height == map.height()) return full;
  ViewGeometry g;
  g.camera = map.camera().Scaled(width, height);
  g.ecef_from_cam = map.ecef_from_cam();
  g.depth.resize(static_cast<size_t>(width) * height);
  const double sx = static_cast<double>(map.width()) / width,
               sy = static_cast<double>(map.height()) / height;
  for (int r = 0; r < height; ++r) {
    for (int c = 0; c < width; ++c) {
      // The new pixel centre's ray is the full-resolution ray through ((c + 0.5) sx, (r + 0.5) sy).
      g.depth[static_cast<size_t>(r) * width + c] =
          static_cast<float>(full.InterpolatedDepth((c + 0.5) * sx, (r + 0.5) * sy));
    }
  }
  return g;
}

double ViewGeometry::InterpolatedDepth(double u, double v, double edge_ratio) const {
  const int w = camera.width, h = camera.height;
  if (!(u >= 0 && v >= 0 && u <= w && v <= h)) return kNaN;
  const int pc = std::min(static_cast<int>(u), w - 1), pr = std::min(static_cast<int>(v), h - 1);
  const double x = u - 0.5, y = v - 0.5;
  const int x0 = static_cast<int>(std::floor(x)), y0 = static_cast<int>(std::floor(y));
  const double ax = x - x0, ay = y - y0;
  auto at = [&](int c, int r) {
    return static_cast<double>(Depth(std::clamp(c, 0, w - 1), std::clamp(r, 0, h - 1)));
  };
  const double d[4] = {at(x0, y0), at(x0 + 1, y0), at(x0, y0 + 1), at(x0 + 1, y0 + 1)};
  bool finite = true;
  double lo = std::numeric_limits<double>::infinity(), hi = 0;
  for (double di : d) {
    finite = finite && std::isfinite(di) && di > 0;
    lo = std::min(lo, di);
    hi = std::max(hi, di);
  }
  if (finite && hi <= (1 + edge_ratio) * lo) {
    const double inv =
        (1 - ay) * ((1 - ax) / d[0] + ax / d[1]) + ay * ((1 - ax) / d[2] + ax / d[3]);
    return 1.0 / inv;
  }
  return Depth(pc, pr);
}

int64_t ViewGeometry::NumValid() const {
  return std::count_if(depth.begin(), depth.end(), [](float d) { return std::isfinite(d); });
}

void ViewGeometry::Check() const {
  camera.Check();
  RIM_CHECK(depth.size() == static_cast<size_t>(camera.width) * camera.height)
      << "view geometry has " << depth.size() << " depths for a " << camera.width << "x"
      << camera.height << " camera";
}

void CorrespondenceOptions::Check() const {
  RIM_CHECK_GE(stride, 1) << "correspondence stride must be >= 1";
  RIM_CHECK(abs_tolerance_m >= 0 && rel_tolerance >= 0 &&
            (abs_tolerance_m > 0 || rel_tolerance > 0))
      << "depth tolerances must be >= 0 and not both 0, got " << abs_tolerance_m << " m, "
      << rel_tolerance;
  RIM_CHECK_GE(edge_ratio, 0) << "edge_ratio must be >= 0";
  RIM_CHECK_GE(border_px, 0) << "border_px must be >= 0";
}

Correspondences ComputeCorrespondences(const ViewGeometry& a, const ViewGeometry& b,
                                       const CorrespondenceOptions& o) {
  Correspondences out;
  out.sampled_valid = ForEachMatch(
      a, b, o, [&](const Eigen::Vector2d& uv_a, const Eigen::Vector2d& uv_b, double z) {
        out.uv_a.push_back(uv_a.cast<float>());
        out.uv_b.push_back(uv_b.cast<float>());
        out.depth_b.push_back(static_cast<float>(z));
      });
  return out;
}

double OverlapFraction(const ViewGeometry& a, const ViewGeometry& b,
                       const CorrespondenceOptions& o) {
  int64_t matched = 0;
  const int64_t valid = ForEachMatch(
      a, b, o, [&](const Eigen::Vector2d&, const Eigen::Vector2d&, double) { ++matched; });
  return valid > 0 ? static_cast<double>(matched) / valid : 0.0;
}

std::vector<uint8_t> WarpPoints(const ViewGeometry& a, const ViewGeometry& b,
                                const std::vector<Eigen::Vector2d>& uv_a,
                                std::vector<Eigen::Vector2d>* uv_b,
                                const CorrespondenceOptions& o) {
  a.Check();
  b.Check();
  o.Check();
  const Warper warp(a, b);
  std::vector<uint8_t> visible(uv_a.size(), 0);
  uv_b->assign(uv_a.size(), Eigen::Vector2d::Zero());
  double z = 0;
  for (size_t k = 0; k < uv_a.size(); ++k) {
    const double d = a.InterpolatedDepth(uv_a[k].x(), uv_a[k].y(), o.edge_ratio);
    if (std::isfinite(d)) visible[k] = warp(uv_a[k], d, o, &(*uv_b)[k], &z) ? 1 : 0;
  }
  return visible;
}

}  // namespace rim
