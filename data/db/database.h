// The on-disk reference database (DESIGN.md "Data on disk"): a folder with
//   area.json            area origin (geodetic + ECEF), format version, how it was made
//   views.csv            one row per view (see ViewRow), or views.shard-<i>-of-<n>.csv per shard
//   images/<id>.jpg|png  the rendered RGB view
//   coords/<id>.rcm      the coordinate map (coord_map.h: 24-bit depth + pose, < 3 bytes/pixel)
//   coords/<id>.dropped  marker of a view removed by the drop rule (so a re-run skips it)
// Reading a database needs geometry only (this header, library rim_db); building one (render,
// merge shards) is build.h (rim_db_build, with the Embree renderer). Writes are atomic (temp +
// rename) and a view's coordinate map is written after its image, so an interrupted render never
// leaves a half-written view and a re-run resumes where it stopped.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "data/db/coord_map.h"
#include "data/geo/attitude.h"
#include "data/geo/camera.h"
#include "data/geo/geodesy.h"
#include "data/geo/rigid3.h"

namespace rim {

struct ViewRow {
  int64_t index = 0;  // position in the full view list (sort key after merges)
  std::string id;
  std::string image;      // relative to the database folder
  std::string coords;     // relative to the database folder
  Rigid3d ecef_from_cam;  // camera pose, world = ECEF
  Geodetic position;      // camera centre (redundant with the pose; for people)
  YawPitchRoll attitude;  // ENU yaw/pitch/roll at the camera (redundant; for people)
  PinholeCamera camera;
  int ix = -1, iy = -1, ialt = -1, ipitch = -1, iyaw = -1;  // grid indices, -1 when not a grid view
  double valid_fraction = 0;
};

void WriteViewsCsv(const std::string& path, const std::vector<ViewRow>& rows);
// Validates every row (finite pose, unit quaternion, positive intrinsics, image and coords paths
// relative and inside the folder: CheckManifestPath); errors name the file
// and row. `lines` (when given) receives each row's line number in the file (blank lines count).
std::vector<ViewRow> ReadViewsCsv(const std::string& path, std::vector<size_t>* lines = nullptr);

void WriteAreaJson(const std::string& path, const EnuFrame& area, const std::string& note);
EnuFrame ReadAreaJson(const std::string& path);

// What a view on disk was rendered with (a coordinate map header, or the builder's .dropped
// marker).
struct RenderedAs {
  PinholeCamera camera;
  Rigid3d ecef_from_cam;
  Eigen::Vector3d origin_ecef;
};

// Tolerances of the cross-checks between a coordinate map's header and its manifest row / area.
constexpr double kCrossCheckPositionM = 0.01;    // camera centre and area origin (1 cm)
constexpr double kCrossCheckRotationRad = 1e-6;  // camera rotation
// Refuses a coordinate map whose header (size, intrinsics, pose, origin) disagrees with its
// views.csv row or the area origin; `where` names the manifest row, the error names the view and
// the file.
void CheckCoordinateHeader(const CoordinateMap& head, const ViewRow& row,
                           const Eigen::Vector3d& origin_ecef, const std::string& coords_path,
                           const std::string& where);
// The same check for any RenderedAs; `what` names the file in the error.
void CheckRenderedAs(const RenderedAs& head, const ViewRow& row, const Eigen::Vector3d& origin_ecef,
                     const std::string& what);

// A database opened for reading: the manifest and area, with per-view files loaded on demand.
class ReferenceDb {
 public:
  // Checks that every view's image and coordinate map exist and that each coordinate map's header
  // agrees with its row and area.json (CheckCoordinateHeader; only headers are read); with
  // require_coordinates = false missing or disagreeing coordinate maps are left to LoadCoordinates
  // (which throws naming them), so a localizer can report them per query instead of refusing the
  // whole database.
  static ReferenceDb Open(const std::string& dir, bool require_coordinates = true);
  const EnuFrame& area() const { return area_; }
  const std::vector<ViewRow>& views() const { return views_; }
  std::string Path(const std::string& relative) const { return dir_ + "/" + relative; }
  CoordinateMap LoadCoordinates(size_t i) const;  // cross-checked with its row and the area

 private:
  std::string dir_;
  EnuFrame area_;
  std::vector<ViewRow> views_;
  std::vector<size_t> lines_;  // views.csv line of each view (for messages)
};

}  // namespace rim
