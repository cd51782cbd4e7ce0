// Loading meshes from files with assimp: OBJ (+MTL), PLY, glTF 2 / GLB, and what else assimp reads.
//
// Georeference (where the mesh is on the Earth), one of:
//   - an origin (lat, lon, h): model coordinates are ENU metres at that origin (z up), after the
//     up-axis fix below;
//   - a 4x4 local-to-ECEF transform (as 3D Tiles carry): ecef = M * model; the area origin is
//     then `origin` when given, else the geodetic point of M applied to the model's bounding-box
//     centre.
// When neither is passed, "<mesh stem>.georef.json" beside the file is read (the format written by
// SaveMeshObj: {"origin": {"lat": .., "lon": .., "h": ..}} and/or {"local_to_ecef": [16 numbers,
// row-major]}, optional "up_axis"); without one loading fails.
//
// Up axis: glTF/GLB are y-up (the glTF convention; 3D Tiles rotate them to z-up with
// (x, y, z) -> (x, -z, y)); every other format is taken as z-up. Override with up_axis.
//
// Errors name the file: unsupported format, unreadable file, no triangles, NaN/Inf vertices.
// Missing texture files are not fatal: the material falls back to its diffuse colour (grey when
// the file sets none) and a warning names the texture and the mesh.
#pragma once

#include <Eigen/Core>

#include <optional>
#include <string>

#include "data/geo/geodesy.h"
#include "data/mesh/mesh.h"

namespace rim {

enum class UpAxis { kAuto, kY, kZ };

struct Georeference {
  std::optional<Geodetic> origin;                // area origin (and model frame when no matrix)
  std::optional<Eigen::Matrix4d> local_to_ecef;  // model -> ECEF
  UpAxis up_axis = UpAxis::kAuto;

  bool empty() const { return !origin && !local_to_ecef; }
  // Reads the JSON format described above; errors name the file.
  static Georeference FromJsonFile(const std::string& path);
  void WriteJsonFile(const std::string& path) const;
};

UpAxis ParseUpAxis(const std::string& s);  // "auto", "y", "z"

Mesh LoadMesh(const std::string& path, const Georeference& georef = {});

}  // namespace rim
