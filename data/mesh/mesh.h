// A triangle mesh of an area, ready for the ray caster: float32 vertices in the area's local ENU
// frame (metres, x East, y North, z Up at the area origin), the origin itself in double
// (DESIGN.md "Frames"). Surface colour comes from, per face's material:
//   base = texture(uv) when the material has a texture, else the material colour;
//   colour = base * interpolated vertex colour when the material uses vertex colours.
// Texture coordinates follow the OBJ/assimp convention: (0, 0) is the bottom-left corner of the
// image, wrap mode is repeat, lookups are bilinear.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>

#include <cstdint>
#include <string>
#include <vector>

#include "data/geo/geodesy.h"

namespace rim {

struct Texture {
  int width = 0;
  int height = 0;
  std::vector<uint8_t> rgb;  // row-major, top row first, 3 bytes per pixel

  // Bilinear lookup with repeat wrap; returns RGB in [0, 1]. uv (0, 0) = bottom-left.
  Eigen::Vector3f Sample(float u, float v) const;
};

struct Material {
  std::string name;
  Eigen::Vector3f color{0.7f, 0.7f, 0.7f};  // RGB in [0, 1]; used when there is no texture
  int texture = -1;                         // index into Mesh::textures, -1 for none
  bool vertex_colors = false;               // multiply by the interpolated vertex colour
};

struct Mesh {
  EnuFrame area;                          // the local frame's origin (double)
  std::vector<Eigen::Vector3f> vertices;  // in the area frame (ENU metres), float32
  std::vector<Eigen::Vector3i> faces;     // vertex indices, counter-clockwise
  std::vector<Eigen::Vector2f> uvs;       // per vertex, empty or vertices.size()
  std::vector<Eigen::Vector3f> colors;    // per vertex RGB in [0, 1], empty or vertices.size()
  std::vector<int> face_material;         // per face, index into materials
  std::vector<Material> materials;
  std::vector<Texture> textures;

  // Throws rim::Error naming `what` (a file name) when the mesh is unusable: no faces, non-finite
  // vertices, indices out of range, per-vertex arrays of the wrong size.
  void Check(const std::string& what) const;
  Eigen::AlignedBox3f Bounds() const;
  // Appends another mesh in the same area frame (materials and textures are appended too).
  void Append(const Mesh& other);
  // Adds a material and returns its index.
  int AddMaterial(const Material& m);
};

// Writes `<path>` (OBJ), `<stem>.mtl`, one PNG per texture and `<stem>.georef.json` (the area
// origin), so LoadMesh(path) reads the same mesh back. Atomic per file.
void SaveMeshObj(const Mesh& mesh, const std::string& path);

}  // namespace rim
