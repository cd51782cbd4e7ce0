// Query sets (DESIGN.md "Data on disk"): a folder with queries.csv, one row per image:
//   id, image (relative path), width, height, fx, fy, cx, cy, and the optional ground truth
//   x_ecef, y_ecef, z_ecef, qw, qx, qy, qz (ecef_from_cam): all seven empty when unknown.
// A NaN or partial pose is an error naming the file and row, never a silent "no ground truth".
//
// Importers:
//   - CrossLoc / EPFL layout: <dir>/<split>/{rgb,poses,calibration}/<stem>.{png|jpg,txt,txt}; a
//   pose
//     file holds a 4x4 camera-to-world matrix (OpenCV camera axes) in a world frame whose origin is
//     `origin_ecef` (ECEF axes; pass zeros for absolute ECEF); a calibration file holds the focal
//     length in pixels; the principal point is the image centre.
//   - DJI-style CSV: columns image, lat, lon, alt, yaw, pitch, roll (degrees; gimbal attitude with
//     the convention of attitude.h: yaw clockwise from north, pitch -90 nadir) plus either
//     fx or hfov_deg columns, or an intrinsics fallback; alt is the WGS84 ellipsoidal height plus
//     `altitude_offset_m` (e.g. the geoid undulation when the CSV holds heights above sea level).
//
// Reading query sets needs geometry only; simulated flights (rendered) are in flight.h.
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "data/geo/camera.h"
#include "data/geo/rigid3.h"

namespace rim {

struct QueryRow {
  std::string id;
  std::string image;
  PinholeCamera camera;
  std::optional<Rigid3d> ecef_from_cam;  // ground truth when known
};

void WriteQueriesCsv(const std::string& path, const std::vector<QueryRow>& rows);

// The heights an imported camera may have (WGS84 ellipsoidal, m): below the Dead Sea shore with
// the geoid's worst undulation, above any UAV's ceiling.
constexpr double kMinQueryHeightM = -1000;
constexpr double kMaxQueryHeightM = 100000;

// What every importer checks before it writes queries.csv (`source` names the input in the
// error): unique ids, image paths relative and inside the query set (CheckManifestPath), and a
// ground-truth position that is finite and (with `check_heights`) at a possible height.
void CheckImportedQueries(const std::vector<QueryRow>& rows, const std::string& source,
                          bool check_heights = true);
std::vector<QueryRow> ReadQueriesCsv(const std::string& path);

// Writes <dir>/queries.csv for images under <dir>/<split>/rgb (paths stay relative to <dir>).
std::vector<QueryRow> ImportCrossLoc(const std::string& dir, const std::string& split,
                                     const Eigen::Vector3d& origin_ecef);
std::vector<QueryRow> ImportDjiCsv(const std::string& csv_path,
                                   const std::optional<PinholeCamera>& fallback,
                                   double altitude_offset_m);

}  // namespace rim
