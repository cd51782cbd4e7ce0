// Simulated flights (the synthetic world's stand-in for real UAV imagery): off-grid trajectories
// with varied altitude, pitch and yaw over an appearance variant of the world, other lighting,
// sensor noise, blur, exposure and JPEG artefacts, other intrinsics. Offline: renders with Embree
// (library rim_db_build); the query sets it writes are read with queries.h.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "data/db/queries.h"
#include "data/geo/camera.h"
#include "data/render/renderer.h"

namespace rim {

// The most images one simulated flight renders (rim queries --num): a flight of 2e9 images ran for
// hours and filled the disk before it wrote queries.csv.
constexpr int kMaxFlightImages = 100000;

struct FlightOptions {
  int num_images = 40;   // 1 to kMaxFlightImages
  double margin_m = 60;  // keep the trajectory this far inside the area
  double altitude_min_m = 480, altitude_max_m = 620;  // ellipsoidal heights
  double pitch_min_deg = -90, pitch_max_deg = -55;
  double yaw_jitter_deg = 25;  // yaw = direction of travel + jitter
  double roll_max_deg = 3;
  double step_m = 25;  // spacing of images along the trajectory
  PinholeCamera camera = PinholeCamera::FromHorizontalFov(640, 480, 70.0);
  double noise_sigma = 3.0;  // Gaussian sensor noise (8-bit levels)
  double blur_max_px = 1.2;  // Gaussian blur sigma drawn in [0, max]
  double exposure_min = 0.75, exposure_max = 1.25;
  int jpeg_min = 60, jpeg_max = 92;
  uint64_t seed = 1;
  bool write_coords = true;  // also coords/<id>.rcm (ground-truth correspondences)
  bool progress = true;

  void Check() const;
};

// Renders a flight over `half_size_m` x `half_size_m` around the area origin into <dir>/images and
// writes <dir>/queries.csv with ground-truth poses, and (write_coords) each query's coordinate map
// <dir>/coords/<id>.rcm of the flight's own world (coord_map.h). Resumable (existing files are
// kept; a missing coordinate map is rendered again).
std::vector<QueryRow> SimulateFlight(const Renderer& renderer, double half_size_m,
                                     const std::string& dir, const FlightOptions& options);

}  // namespace rim
