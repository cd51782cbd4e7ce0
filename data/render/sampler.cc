#include "data/render/sampler.h"

#include <algorithm>
#include <cmath>
#include <cstdio>

#include "data/core/check.h"
#include "data/core/random.h"

namespace rim {

GridOptions GridOptions::Urbanscape() {
  GridOptions g;
  g.spacing_m = 20;
  g.altitudes_m = {500, 575, 650, 725, 800};
  g.pitches_deg = {-75};
  g.yaws_deg = {0, 90, 180, 270};
  return g;
}

GridOptions GridOptions::Park() {
  GridOptions g;
  g.spacing_m = 20;
  g.altitudes_m = {540, 565, 590};
  g.pitches_deg = {-90, -60};
  g.yaws_deg = {0, 90, 180, 270};
  return g;
}

void GridOptions::Check() const {
  RIM_CHECK(spacing_m > 0 && std::isfinite(spacing_m))
      << "grid spacing must be positive, got " << spacing_m;
  RIM_CHECK(x_max >= x_min && y_max >= y_min) << "grid rectangle is empty: x [" << x_min << ", "
                                              << x_max << "], y [" << y_min << ", " << y_max << "]";
  RIM_CHECK(!altitudes_m.empty() && !pitches_deg.empty() && !yaws_deg.empty())
      << "grid needs at least one altitude, pitch and yaw";
  for (double p : pitches_deg)
    RIM_CHECK(p >= -90 && p <= 90) << "pitch must be in [-90, 90] degrees, got " << p;
  for (double a : altitudes_m) RIM_CHECK(std::isfinite(a)) << "altitude must be finite";
  RIM_CHECK(polygon.empty() || polygon.size() >= 3)
      << "a clip polygon needs at least 3 vertices, got " << polygon.size();
  RIM_CHECK(min_valid_fraction >= 0 && min_valid_fraction <= 1)
      << "min_valid_fraction must be in [0, 1]";
  const double nx = (x_max - x_min) / spacing_m + 1, ny = (y_max - y_min) / spacing_m + 1;
  RIM_CHECK(nx * ny * altitudes_m.size() * pitches_deg.size() * yaws_deg.size() < 1e8)
      << "grid would have more than 1e8 views";
}

bool PointInPolygon(const Eigen::Vector2d& p, const std::vector<Eigen::Vector2d>& poly) {
  const size_t n = poly.size();
  bool inside = false;
  for (size_t i = 0, j = n - 1; i < n; j = i++) {
    const Eigen::Vector2d& a = poly[i];
    const Eigen::Vector2d& b = poly[j];
    // On the segment (within 1e-9 m): inside.
    const Eigen::Vector2d ab = b - a, ap = p - a;
    const double cross = ab.x() * ap.y() - ab.y() * ap.x();
    const double dot = ab.dot(ap);
    if (std::abs(cross) <= 1e-9 * std::max(1.0, ab.norm()) && dot >= 0 && dot <= ab.squaredNorm())
      return true;
    if ((a.y() > p.y()) != (b.y() > p.y())) {
      const double x = a.x() + (p.y() - a.y()) * (b.x() - a.x()) / (b.y() - a.y());
      if (p.x() < x) inside = !inside;
    }
  }
  return inside;
}

std::vector<ViewSpec> GridViews(const EnuFrame& area, const GridOptions& o) {
  o.Check();
  const int nx = static_cast<int>(std::floor((o.x_max - o.x_min) / o.spacing_m + 1e-9)) + 1;
  const int ny = static_cast<int>(std::floor((o.y_max - o.y_min) / o.spacing_m + 1e-9)) + 1;
  std::vector<ViewSpec> views;
  int64_t index = 0;
  for (int iy = 0; iy < ny; ++iy) {
    for (int ix = 0; ix < nx; ++ix) {
      const Eigen::Vector2d xy(o.x_min + ix * o.spacing_m, o.y_min + iy * o.spacing_m);
      if (!o.polygon.empty() && !PointInPolygon(xy, o.polygon)) continue;
      const Geodetic ground = area.EnuToGeodetic({xy.x(), xy.y(), 0.0});
      for (size_t ia = 0; ia < o.altitudes_m.size(); ++ia) {
        for (size_t ip = 0; ip < o.pitches_deg.size(); ++ip) {
          for (size_t iw = 0; iw < o.yaws_deg.size(); ++iw) {
            ViewSpec v;
            v.index = index++;
            v.ix = ix;
            v.iy = iy;
            v.ialt = static_cast<int>(ia);
            v.ipitch = static_cast<int>(ip);
            v.iyaw = static_cast<int>(iw);
            char id[64];
            std::snprintf(id, sizeof(id), "g%04d_%04d_a%d_p%d_y%d", ix, iy, v.ialt, v.ipitch,
                          v.iyaw);
            v.id = id;
            v.position = {ground.lat_deg, ground.lon_deg, o.altitudes_m[ia]};
            v.attitude = {o.yaws_deg[iw], o.pitches_deg[ip], o.roll_deg};
            v.ecef_from_cam = EcefFromCamPose(v.position, v.attitude);
            views.push_back(std::move(v));
          }
        }
      }
    }
  }
  return views;
}

void PositiveOptions::Check() const {
  RIM_CHECK_GE(count, 0) << "positive count must be >= 0";
  RIM_CHECK(max_horizontal_m >= 0 && max_vertical_m >= 0 && max_yaw_deg >= 0 &&
            max_pitch_deg >= 0 && max_roll_deg >= 0)
      << "perturbation bounds must be >= 0";
}

namespace {
uint64_t Mix(uint64_t z) { return SplitMix64(z); }
}  // namespace

std::vector<ViewSpec> PoseNearViews(const Rigid3d& ecef_from_cam, const std::string& query_id,
                                    int64_t query_index, const PositiveOptions& o) {
  o.Check();
  Geodetic g;
  YawPitchRoll ypr;
  GeodeticAttitudeFromPose(ecef_from_cam, &g, &ypr);
  const EnuFrame local(g);
  uint64_t state = Mix(o.seed ^ Mix(static_cast<uint64_t>(query_index) + 0x70515ull));
  auto uniform = [&state](double a, double b) {
    state = Mix(state);
    return a + (b - a) * ((state >> 11) * (1.0 / 9007199254740992.0));
  };
  std::vector<ViewSpec> out;
  for (int k = 0; k < o.count; ++k) {
    double dx, dy;
    do {
      dx = uniform(-1, 1);
      dy = uniform(-1, 1);
    } while (dx * dx + dy * dy > 1);
    const Eigen::Vector3d offset(dx * o.max_horizontal_m, dy * o.max_horizontal_m,
                                 uniform(-1, 1) * o.max_vertical_m);
    ViewSpec v;
    v.index = query_index * std::max(1, o.count) + k;
    v.id = query_id + "_pos" + std::to_string(k);
    v.position = local.EnuToGeodetic(offset);
    v.attitude.yaw_deg = ypr.yaw_deg + uniform(-1, 1) * o.max_yaw_deg;
    v.attitude.pitch_deg =
        std::clamp(ypr.pitch_deg + uniform(-1, 1) * o.max_pitch_deg, -90.0, 90.0);
    v.attitude.roll_deg = ypr.roll_deg + uniform(-1, 1) * o.max_roll_deg;
    v.ecef_from_cam = EcefFromCamPose(v.position, v.attitude);
    out.push_back(std::move(v));
  }
  return out;
}

Shard Shard::Parse(const std::string& s) {
  // Digits only, within range: "0/99999999999" is refused, not overflowed.
  constexpr long long kMaxShards = 1000000;
  const size_t slash = s.find('/');
  auto number = [&](const std::string& part, const char* what) {
    RIM_CHECK(!part.empty() && part.size() <= 18 &&
              part.find_first_not_of("0123456789") == std::string::npos)
        << "shard must look like i/n (for example 0/4), got '" << s << "'";
    const long long v = std::stoll(part);
    RIM_CHECK(v <= kMaxShards) << "shard '" << s << "': " << what << " " << part
                               << " is out of range (at most " << kMaxShards << ")";
    return static_cast<int>(v);
  };
  RIM_CHECK(slash != std::string::npos)
      << "shard must look like i/n (for example 0/4), got '" << s << "'";
  Shard sh;
  sh.index = number(s.substr(0, slash), "index");
  sh.count = number(s.substr(slash + 1), "count");
  RIM_CHECK(sh.count >= 1 && sh.index < sh.count)
      << "shard i/n needs 0 <= i < n, got '" << s << "'";
  return sh;
}

std::string Shard::Suffix() const {
  return "shard-" + std::to_string(index) + "-of-" + std::to_string(count);
}

}  // namespace rim
