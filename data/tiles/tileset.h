// 3D Tiles (1.0 and 1.1) as a mesh source: the tile tree of a tileset.json, level-of-detail
// selection for a set of reference views, and the selected tiles' contents merged into one Mesh
// in the area's ENU frame.
//
// The tree: `transform` (column-major 4x4, chained from the root), `boundingVolume` (box, region,
// sphere), `geometricError`, `refine` (ADD / REPLACE, inherited from the parent; legacy lower
// case accepted), `content.uri` (legacy `url`) and 1.1 `contents[]`. A content that is another
// tileset.json is an external tileset: its root becomes the referencing tile's child, read only
// when the traversal reaches it; a cycle of references is an error naming both files.
//
// Contents (content.cc): b3dm (feature table RTC_CENTER; batch tables skipped), glb / glTF,
// cmpt of those; CESIUM_RTC; the glTF y-up -> z-up rotation 3D Tiles prescribes for glTF content;
// KHR_draco_mesh_compression (libdraco), KHR_mesh_quantization, KHR_texture_transform; JPEG /
// PNG / WebP textures (OpenCV). Point clouds (pnts), instanced models (i3dm) and textures that do
// not decode (KTX2 / Basis) are skipped and counted; Load() warns once per kind with the count.
//
// Georeference: every vertex goes tile frame -> ECEF -> area ENU in double precision and is
// stored as float32 relative to the area origin (DESIGN.md "Frames"). The area origin is the
// root bounding volume's centre (a region's at its minimum height) unless one is given.
//
// Level of detail (Select): a tile is detailed enough for the views when its screen-space error
// from the lowest view, geometricError * focal_px / distance, is at most max_sse pixels, where
// distance is the lowest camera height minus the top of the tile's bounding volume (at least
// 1 m): the views' ground sampling distance times max_sse bounds the geometric error. CesiumJS's
// default maximumScreenSpaceError is 16 px. A tile that is not detailed enough is refined: its
// children replace it (REPLACE) or are added to it (ADD). Tiles whose bounding volume does not
// meet the requested area are skipped without reading their contents.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>

#include <map>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "data/geo/camera.h"
#include "data/geo/geodesy.h"
#include "data/geo/rigid3.h"
#include "data/mesh/mesh.h"

namespace rim {

struct BoundingVolume {
  enum class Kind { kBox, kRegion, kSphere };
  Kind kind = Kind::kBox;
  // box: centre (3) then the three half-axis vectors (9), in the tile frame;
  // region: west, south, east, north (radians), minimum and maximum height (m);
  // sphere: centre (3) and radius, in the tile frame.
  std::vector<double> values;
};

struct Tile {
  BoundingVolume volume;
  Eigen::Matrix4d ecef_from_tile = Eigen::Matrix4d::Identity();  // chained from the root
  double geometric_error = 0;
  bool refine_add = false;            // ADD, else REPLACE
  std::vector<std::string> contents;  // renderable content files (absolute paths)
  std::vector<std::string> external;  // external tileset.json files, not yet read
  std::vector<int> children;
  int parent = -1;
  std::string source;              // the tileset.json that declares the tile
  std::vector<std::string> chain;  // tileset files from the root to `source` (cycle check)
  Eigen::AlignedBox3d enu_bounds;  // the bounding volume's box in the area frame
};

// What the views need: where they look and how fine. Defaults select the finest tiles of the
// whole tileset.
struct LodRequest {
  std::optional<Eigen::AlignedBox2d> area;  // ENU x/y to cover; none = the whole tileset
  double focal_px = 0;                      // 0: refine to the leaves
  double min_view_z = 0;                    // lowest camera height in the area frame (m)
  double max_sse = 16;                      // screen-space error bound (px)
};

// The request of a set of views (ECEF camera poses, one camera): the lowest camera height, the
// focal length, and the area they see: each view's position widened by how far it sees, its
// height above `ground_z` (the area frame's lowest ground) times the tangent of its steepest
// corner ray's angle from nadir (at most 80 degrees).
LodRequest LodForViews(const EnuFrame& area, double ground_z,
                       const std::vector<Rigid3d>& ecef_from_cams, const PinholeCamera& camera,
                       double max_sse);

// Counts of what Load() read and skipped.
struct TilesetLoadStats {
  int tiles_selected = 0;
  int contents_read = 0;
  int missing_contents = 0;            // content files that do not exist (warned, skipped)
  std::map<std::string, int> skipped;  // kind ("pnts", "i3dm", "texture ktx2", ...) -> count
  uint64_t bytes_read = 0;
  std::map<std::string, int> textures_by_file;  // shared image file -> mesh texture (decoded once)
};

// Decoded tile contents kept between loads (the blocks of one render share their border tiles);
// the least recently used go when the cache holds more than its budget.
class TileCache {
 public:
  explicit TileCache(uint64_t budget_bytes) : budget_(budget_bytes) {}
  // The content of tile `tile` (its file, its frame) in the area frame; read on a miss.
  std::shared_ptr<const Mesh> Get(int tile, const std::string& path,
                                  const Eigen::Matrix4d& ecef_from_tile, const EnuFrame& area,
                                  TilesetLoadStats* stats);
  uint64_t bytes() const { return bytes_; }
  int hits() const { return hits_; }
  int misses() const { return misses_; }
  static uint64_t MeshBytes(const Mesh& m);

 private:
  struct Entry {
    std::shared_ptr<const Mesh> mesh;
    uint64_t bytes = 0;
    uint64_t last_use = 0;
  };
  std::map<std::string, Entry> entries_;
  uint64_t budget_, bytes_ = 0, clock_ = 0;
  int hits_ = 0, misses_ = 0;
};

class Tileset {
 public:
  // Reads the root tileset.json (external tilesets are read when a traversal reaches them).
  // Errors name the file: missing, not JSON, no root, bad transform or bounding volume.
  static Tileset Open(const std::string& path, const std::optional<Geodetic>& origin = {});

  const EnuFrame& area() const { return area_; }
  const std::string& path() const { return path_; }
  // The root bounding volume's box in the area frame.
  Eigen::AlignedBox3d RootBounds() const { return tiles_.at(0).enu_bounds; }
  const std::vector<Tile>& tiles() const { return tiles_; }

  // The tiles whose contents the views need (indices into tiles(), depth-first order). Reads
  // external tilesets on the way, so the tree may grow.
  std::vector<int> Select(const LodRequest& request);
  // Select, then read the selected tiles' contents into one mesh in the area frame (through
  // `cache` when given).
  Mesh Load(const LodRequest& request, TilesetLoadStats* stats = nullptr,
            TileCache* cache = nullptr);

  // True when `path` names a tileset (a .json file) rather than a mesh file.
  static bool IsTilesetPath(const std::string& path);

 private:
  friend struct TilesetReader;  // tileset.cc: parses tile JSON into tiles_
  void ReadTree(const std::string& file, int parent, const Eigen::Matrix4d& parent_ecef,
                bool parent_add, const std::vector<std::string>& chain);
  void Expand(int tile);
  void ComputeBounds(size_t first);  // enu_bounds of tiles_[first..] in the area frame
  bool Meets(const Tile& t, const LodRequest& r) const;
  bool DetailedEnough(const Tile& t, const LodRequest& r) const;
  void Visit(int tile, const LodRequest& r, std::vector<int>* out);

  std::string path_;
  std::optional<Geodetic> origin_;
  EnuFrame area_;
  std::vector<Tile> tiles_;
};

// Reads one content file (b3dm, glb, glTF, cmpt; pnts / i3dm counted as skipped) of a tile whose
// frame maps to ECEF by `ecef_from_tile`, appending its triangles to `mesh` in the mesh's area
// frame. Errors name the file (truncated, bad header, Draco that does not decode, NaN vertices).
void AppendTileContent(const std::string& path, const Eigen::Matrix4d& ecef_from_tile, Mesh* mesh,
                       TilesetLoadStats* stats);

}  // namespace rim
