// The procedural synthetic world: the embedded default scene, standing in for real areas (Google 3D
// Tiles, SfM meshes) when none is at hand. A georeferenced, textured terrain with roads (lane
// markings, cars), blocks of buildings of varied heights (facade and roof textures, per-building
// tint), parking lots, plazas, fields with crop stripes, parks with trees and paths, ponds and a
// river. Texture is multi-scale (value-noise octaves from metres to decimetres plus per-object
// detail), so it does not repeat at the scale of a view and local features are meaningful.
//
// Determinism: every random choice flows from `seed` (layout) and `variant` (appearance). The same
// options give a bit-identical mesh on every machine (own SplitMix64 hashing, no std::
// distributions).
//
// Variants model what differs between a mesh and a real flight: variant 0 is the reference
// appearance; variant k > 0 keeps the layout but shifts the season (crop colours, grass, foliage),
// reshuffles cars and changes a fraction of the buildings (removed, or a different height).
//
// Areas: WorldPreset("train" | "urban" | "park") give three disjoint areas a few km apart (like
// Urbanscape-OOP for fine-tuning vs Urbanscape and Park for zero-shot tests).
#pragma once

#include <cstdint>
#include <string>

#include "data/geo/geodesy.h"
#include "data/mesh/mesh.h"

namespace rim {

struct WorldOptions {
  std::string style = "urban";  // "urban" (dense, tall), "park" (vegetation, water), "mixed"
  Geodetic origin{46.5190, 6.5660, 400.0};  // area origin (centre of the square), WGS84
  double size_m = 480;                      // side of the square area centred on the origin
  double terrain_cell_m = 8;                // terrain grid step
  double texel_m = 0.25;                    // ground texture resolution (metres per texel)
  double relief_m = 10;                     // terrain relief amplitude
  uint64_t seed = 1;                        // layout seed
  int variant = 0;                          // appearance variant (0 = reference)
  double changed_buildings = 0.08;          // fraction of buildings changed when variant != 0

  void Check() const;
};

// Named areas: "train" (mixed), "urban", "park"; disjoint squares of `size_m`.
WorldOptions WorldPreset(const std::string& area);

Mesh MakeSyntheticWorld(const WorldOptions& options);

// Terrain height (area frame z, metres) at (x, y) in the area frame; buildings and trees excluded.
double WorldTerrainHeight(const WorldOptions& options, double x, double y);

}  // namespace rim
