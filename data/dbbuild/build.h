// Building reference databases (offline, library rim_db_build): rendering grid views with the
// Embree renderer into the folder layout of database.h, resumably, and merging the shards of a
// render farm. Reading them back needs only database.h.
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "data/db/database.h"
#include "data/render/renderer.h"
#include "data/render/sampler.h"

namespace rim {

struct BuildOptions {
  PinholeCamera camera = PinholeCamera::FromHorizontalFov(720, 480, 60.0);
  RenderOptions render;
  std::string image_format = "jpg";  // "jpg" or "png"
  int jpeg_quality = 95;
  double depth_step_m = 1e-3;       // coordinate map quantisation
  double min_valid_fraction = 0.5;  // drop rule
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
  int64_t rendered = 0;  // rendered in this run
  int64_t resumed = 0;   // already on disk, skipped
  int64_t dropped = 0;   // removed by the drop rule (this run or before)
  int64_t kept = 0;      // rows in the manifest
  double seconds = 0;
  uint64_t image_bytes = 0;
  uint64_t coord_bytes = 0;
  int64_t pixels = 0;  // pixels of kept views
  int64_t stale_temp_removed =
      0;  // leftover "*.tmp-<pid>" files of dead processes removed at start
};

// Renders `views` (already sharded) into `dir` and writes the manifest `options.manifest`. Starts
// by removing temporary files left by killed runs; an error before any view is complete removes a
// `dir` that this call created.
BuildReport BuildDatabase(const Renderer& renderer, const std::vector<ViewSpec>& views,
                          const std::string& dir, const BuildOptions& options);

// A mesh and its renderer, kept together (the renderer reads the mesh while rendering).
struct RenderScene {
  RenderScene(Mesh m, int build_threads) : mesh(std::move(m)), renderer(mesh, build_threads) {}
  Mesh mesh;
  Renderer renderer;
};

// As BuildDatabase, for a mesh too large to hold at once (a 3D Tiles area): views[i] belongs to
// block block_of[i]; the views are rendered block by block, each with the scene
// `scene_for(block)` makes when the first view of that block needs rendering (the previous
// block's scene is released first; a block whose views are all on disk is never made). The
// manifest lists the views in their given order, as BuildDatabase does, so the database is the
// same whatever the blocks when each block's scene holds what its views see. `area` is the
// scenes' common area frame.
using SceneFactory = std::function<std::unique_ptr<RenderScene>(int block)>;
BuildReport BuildDatabaseInBlocks(const EnuFrame& area, const std::vector<ViewSpec>& views,
                                  const std::vector<int>& block_of, const SceneFactory& scene_for,
                                  const std::string& dir, const BuildOptions& options);

// Joins shard manifests found in `inputs` (folders; each may hold several) into `out`/views.csv,
// copying images and coordinate maps when a folder differs from `out`. Requires every shard i of
// the same n exactly once and identical area origins. Returns the number of rows.
int64_t MergeShards(const std::vector<std::string>& inputs, const std::string& out);

}  // namespace rim
