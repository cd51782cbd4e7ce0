// The on-disk reference database (DESIGN.md "Data on disk"): a folder with
//   area.json            area origin (geodetic + ECEF), format version, how it was made
//   views.csv            one row per view (see ViewRow), or views.shard-<i>-of-<n>.csv per shard
//   images/<id>.jpg|png  the rendered RGB view
//   coords/<id>.rcm      the coordinate map (coord_map.h: 24-bit depth + pose, < 3 bytes/pixel)
//   coords/<id>.dropped  marker of a view removed by the drop rule (so a re-run skips it)
// Writes are atomic (temp + rename) and a view's coordinate map is written after its image, so an
// interrupted render never leaves a half-written view and a re-run resumes where it stopped.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "data/db/coord_map.h"
#include "data/geo/attitude.h"
#include "data/geo/camera.h"
#include "data/geo/geodesy.h"
#include "data/render/renderer.h"
#include "data/render/sampler.h"

namespace rim {

struct ViewRow {
  int64_t index = 0;           // position in the full view list (sort key after merges)
  std::string id;
  std::string image;           // relative to the database folder
  std::string coords;          // relative to the database folder
  Rigid3d ecef_from_cam;       // camera pose, world = ECEF
  Geodetic position;           // camera centre (redundant with the pose; for people)
  YawPitchRoll attitude;       // ENU yaw/pitch/roll at the camera (redundant; for people)
  PinholeCamera camera;
  int ix = -1, iy = -1, ialt = -1, ipitch = -1, iyaw = -1;  // grid indices, -1 when not a grid view
  double valid_fraction = 0;
};

void WriteViewsCsv(const std::string& path, const std::vector<ViewRow>& rows);
// Validates every row (finite pose, unit quaternion, positive intrinsics, image and coords paths
// relative and inside the folder: CheckManifestPath); errors name the file
// and row.
std::vector<ViewRow> ReadViewsCsv(const std::string& path);

void WriteAreaJson(const std::string& path, const EnuFrame& area, const std::string& note);
EnuFrame ReadAreaJson(const std::string& path);

struct BuildOptions {
  PinholeCamera camera = PinholeCamera::FromHorizontalFov(720, 480, 60.0);
  RenderOptions render;
  std::string image_format = "jpg";  // "jpg" or "png"
  int jpeg_quality = 95;
  double depth_step_m = 1e-3;        // coordinate map quantisation
  double min_valid_fraction = 0.5;   // drop rule
  std::string manifest = "views.csv";
  bool progress = true;
  std::string label = "render";
  // A resumed view must have been rendered with this request's pose, camera and area origin (read
  // from its coordinate map header, or from its .dropped marker); one that differs is an error
  // naming the view and what differs, unless `overwrite`, which renders such views again.
  bool overwrite = false;
  // false: a build that keeps no view (all dropped, an empty grid or shard) is an error and writes
  // no manifest (rim render without --allow-empty).
  bool allow_empty = true;

  void Check() const;
};

struct BuildReport {
  int64_t rendered = 0;   // rendered in this run
  int64_t resumed = 0;    // already on disk, skipped
  int64_t dropped = 0;    // removed by the drop rule (this run or before)
  int64_t kept = 0;       // rows in the manifest
  double seconds = 0;
  uint64_t image_bytes = 0;
  uint64_t coord_bytes = 0;
  int64_t pixels = 0;     // pixels of kept views
  int64_t stale_temp_removed = 0;  // leftover "*.tmp-<pid>" files of dead processes removed at start
};

// Renders `views` (already sharded) into `dir` and writes the manifest `options.manifest`. Starts by
// removing temporary files left by killed runs; an error before any view is complete removes a
// `dir` that this call created.
BuildReport BuildDatabase(const Renderer& renderer, const std::vector<ViewSpec>& views, const std::string& dir,
                          const BuildOptions& options);

// Joins shard manifests found in `inputs` (folders; each may hold several) into `out`/views.csv,
// copying images and coordinate maps when a folder differs from `out`. Requires every shard i of
// the same n exactly once and identical area origins. Returns the number of rows.
int64_t MergeShards(const std::vector<std::string>& inputs, const std::string& out);

// Tolerances of the cross-checks between a coordinate map's header and its manifest row / area.
constexpr double kCrossCheckPositionM = 0.01;   // camera centre and area origin (1 cm)
constexpr double kCrossCheckRotationRad = 1e-6;  // camera rotation
// Refuses a coordinate map whose header (size, intrinsics, pose, origin) disagrees with its views.csv
// row or the area origin; `where` names the manifest row, the error names the view and the file.
void CheckCoordinateHeader(const CoordinateMap& head, const ViewRow& row, const Eigen::Vector3d& origin_ecef,
                           const std::string& coords_path, const std::string& where);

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
};

}  // namespace rim
