// Writes a mesh as a 3D Tiles tileset (for tests and the demo: the synthetic world in the form
// the paper's reference databases come in).
//
// Layout: DIR/tileset.json, DIR/tiles/root.<ext>, DIR/tiles/<col>_<row>.<ext>,
// DIR/tiles/textures/t<k>.jpg. Two levels of detail with REPLACE refinement:
//   - the root: the ground only (the faces of `ground_material`, or every face when the mesh has
//     none), its textures downsampled `coarse_factor` times; its geometricError is the height of
//     what it leaves out (the tallest non-ground vertex above the lowest ground vertex), or the
//     coarse texel size when nothing is left out;
//   - `grid` x `grid` children covering the mesh's horizontal bounds, each with every face whose
//     centroid falls in it, geometricError 0.
// The root's transform is the area's ENU -> ECEF (double precision); each tile's vertices are
// stored relative to its centre (the b3dm feature table's RTC_CENTER, or for glb the node's
// translation), rotated to glTF's y-up. Textures a tile uses inside [0, 1] are cropped to the
// part it needs and embedded; repeating textures are written once and shared by URI. With
// `draco`, primitives are KHR_draco_mesh_compression with 18-bit positions and texture
// coordinates (sub-millimetre on tiles of a few hundred metres) and 10-bit colours.
// Every file is written atomically; tileset.json last.
#pragma once

#include <cstdint>
#include <string>

#include "data/mesh/mesh.h"

namespace rim {

struct TilesetWriteOptions {
  int grid = 2;                 // children per side
  bool draco = true;            // KHR_draco_mesh_compression
  std::string format = "b3dm";  // b3dm (3D Tiles 1.0) or glb (1.1)
  int jpeg_quality = 95;
  int coarse_factor = 8;  // the root's texture downsampling
  std::string ground_material = "ground";

  void Check() const;
};

struct TilesetWriteReport {
  int tiles = 0;
  uint64_t bytes = 0;
  double root_geometric_error = 0;
};

TilesetWriteReport WriteTileset(const Mesh& mesh, const std::string& dir,
                                const TilesetWriteOptions& options = {});

}  // namespace rim
