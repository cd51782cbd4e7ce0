// Which views to render (Section 3.2 and 4.1 of the RIM paper).
//
// Grid sampler: the Cartesian product G_xy x H x Theta x Psi of horizontal positions, altitudes,
// pitches and yaws with roll fixed, N = N_xy |H| |Theta| |Psi|. G_xy is a square grid of nominal
// spacing over a rectangle of the area's ENU plane, optionally clipped to a polygon (points inside
// or on the boundary are kept). A camera stands at the geodetic point below its ENU grid position
// at an ellipsoidal height from H (the paper's altitudes; see DESIGN.md for the frames).
// Order: y (north) index, x (east) index, altitude, pitch, yaw; a view's id spells its indices
// ("g0003_0012_a1_p0_y2") so ids are stable across shards and re-runs.
//
// Drop rule: a rendered view is kept when at least `min_valid_fraction` of its pixels hit the mesh
// (default 0.5: views hanging over the area's edge or into the sky are dropped).
//
// Pose-near positives (training only): around a known query pose, `count` views with the camera
// centre moved uniformly within a horizontal disk of radius max_horizontal_m and by up to
// +-max_vertical_m, and yaw/pitch/roll moved uniformly by up to +-max_*_deg (pitch clamped to
// [-90, 90]). Seeded: the same (seed, query index) gives the same perturbations everywhere.
//
// Shards: `--shard i/n` keeps the views whose position in the full list is i modulo n, so n
// machines render disjoint, interleaved (load-balanced) slices of one database.
#pragma once

#include <Eigen/Core>

#include <cstdint>
#include <string>
#include <vector>

#include "data/geo/attitude.h"
#include "data/geo/geodesy.h"
#include "data/geo/rigid3.h"

namespace rim {

struct GridOptions {
  double x_min = -100, x_max = 100;  // rectangle in the area ENU frame (metres)
  double y_min = -100, y_max = 100;
  std::vector<Eigen::Vector2d> polygon;  // optional clip polygon (ENU x, y); empty = rectangle
  double spacing_m = 20;                 // nominal horizontal spacing
  std::vector<double> altitudes_m{500, 575, 650, 725, 800};  // WGS84 ellipsoidal heights
  std::vector<double> pitches_deg{-75};
  std::vector<double> yaws_deg{0, 90, 180, 270};
  double roll_deg = 0;              // fixed roll
  double min_valid_fraction = 0.5;  // drop rule (see above)

  // The paper's presets (Section 4.1) over the given rectangle.
  static GridOptions Urbanscape();  // 20 m; altitudes {500, 575, 650, 725, 800}; pitch -75; 4 yaws
  static GridOptions Park();        // 20 m; altitudes {540, 565, 590}; pitches {-90, -60}; 4 yaws
  void Check() const;
};

struct ViewSpec {
  int64_t index = 0;  // position in the full (unsharded) list
  std::string id;
  int ix = -1, iy = -1, ialt = -1, ipitch = -1,
      iyaw = -1;  // grid indices (-1 when not a grid view)
  Geodetic position;
  YawPitchRoll attitude;
  Rigid3d ecef_from_cam;
};

std::vector<ViewSpec> GridViews(const EnuFrame& area, const GridOptions& options);

struct PositiveOptions {
  int count = 4;                 // positives per query
  double max_horizontal_m = 10;  // radius of the horizontal disk
  double max_vertical_m = 5;
  double max_yaw_deg = 10;
  double max_pitch_deg = 5;
  double max_roll_deg = 2;
  uint64_t seed = 0;

  void Check() const;
};

// Positives for one query; ids are "<query_id>_pos<k>".
std::vector<ViewSpec> PoseNearViews(const Rigid3d& ecef_from_cam_query, const std::string& query_id,
                                    int64_t query_index, const PositiveOptions& options);

struct Shard {
  int index = 0;
  int count = 1;

  static Shard Parse(const std::string& s);  // "i/n" with 0 <= i < n
  bool Contains(int64_t view_index) const { return view_index % count == index; }
  std::string Suffix() const;  // "shard-<i>-of-<n>"
};

template <typename T>
std::vector<T> SelectShard(const std::vector<T>& views, const Shard& shard) {
  std::vector<T> out;
  for (const T& v : views) {
    if (shard.Contains(v.index)) out.push_back(v);
  }
  return out;
}

// True when p is inside the polygon or on its boundary.
bool PointInPolygon(const Eigen::Vector2d& p, const std::vector<Eigen::Vector2d>& polygon);

}  // namespace rim
