// Query sets (DESIGN.md "Data on disk"): a folder with queries.csv, one row per image:
//   id, image (relative path), width, height, fx, fy, cx, cy, and the optional ground truth
//   x_ecef, y_ecef, z_ecef, qw, qx, qy, qz (ecef_from_cam): all seven empty when unknown.
// A NaN or partial pose is an error naming the file and row, never a silent "no ground truth".
//
// Importers:
//   - CrossLoc / EPFL layout: <dir>/<split>/{rgb,poses,calibration}/<stem>.{png|jpg,txt,txt}; a pose
//     file holds a 4x4 camera-to-world matrix (OpenCV camera axes) in a world frame whose origin is
//     `origin_ecef` (ECEF axes; pass zeros for absolute ECEF); a calibration file holds the focal
//     length in pixels; the principal point is the image centre.
//   - DJI-style CSV: columns image, lat, lon, alt, yaw, pitch, roll (degrees; gimbal attitude with
//     the convention of attitude.h: yaw clockwise from north, pitch -90 nadir) plus either
//     fx or hfov_deg columns, or an intrinsics fallback; alt is the WGS84 ellipsoidal height plus
//     `altitude_offset_m` (e.g. the geoid undulation when the CSV holds heights above sea level).
//
// Simulated flights (the synthetic world's stand-in for real UAV imagery): off-grid trajectories
// with varied altitude, pitch and yaw over an appearance variant of the world, other lighting,
// sensor noise, blur, exposure and JPEG artefacts, other intrinsics.
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "data/geo/camera.h"
#include "data/geo/rigid3.h"
#include "data/render/renderer.h"

namespace rim {

struct QueryRow {
  std::string id;
  std::string image;
  PinholeCamera camera;
  std::optional<Rigid3d> ecef_from_cam;  // ground truth when known
};

void WriteQueriesCsv(const std::string& path, const std::vector<QueryRow>& rows);
std::vector<QueryRow> ReadQueriesCsv(const std::string& path);

// Writes <dir>/queries.csv for images under <dir>/<split>/rgb (paths stay relative to <dir>).
std::vector<QueryRow> ImportCrossLoc(const std::string& dir, const std::string& split,
                                     const Eigen::Vector3d& origin_ecef);
std::vector<QueryRow> ImportDjiCsv(const std::string& csv_path, const std::optional<PinholeCamera>& fallback,
                                   double altitude_offset_m);

struct FlightOptions {
  int num_images = 40;
  double margin_m = 60;                     // keep the trajectory this far inside the area
  double altitude_min_m = 480, altitude_max_m = 620;  // ellipsoidal heights
  double pitch_min_deg = -90, pitch_max_deg = -55;
  double yaw_jitter_deg = 25;               // yaw = direction of travel + jitter
  double roll_max_deg = 3;
  double step_m = 25;                       // spacing of images along the trajectory
  PinholeCamera camera = PinholeCamera::FromHorizontalFov(640, 480, 70.0);
  double noise_sigma = 3.0;                 // Gaussian sensor noise (8-bit levels)
  double blur_max_px = 1.2;                 // Gaussian blur sigma drawn in [0, max]
  double exposure_min = 0.75, exposure_max = 1.25;
  int jpeg_min = 60, jpeg_max = 92;
  uint64_t seed = 1;
  bool write_coords = true;                 // also coords/<id>.rcm (ground-truth correspondences)
  bool progress = true;

  void Check() const;
};

// Renders a flight over `half_size_m` x `half_size_m` around the area origin into <dir>/images and
// writes <dir>/queries.csv with ground-truth poses, and (write_coords) each query's coordinate map
// <dir>/coords/<id>.rcm of the flight's own world (coord_map.h). Resumable (existing files are kept;
// a missing coordinate map is rendered again).
std::vector<QueryRow> SimulateFlight(const Renderer& renderer, double half_size_m, const std::string& dir,
                                     const FlightOptions& options);

}  // namespace rim
