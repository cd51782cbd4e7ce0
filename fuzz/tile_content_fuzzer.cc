// Fuzz target over the 3D Tiles content reader (data/tiles/content.cc: b3dm / cmpt containers,
// glTF through tinygltf, Draco through libdraco): any bytes are refused with a rim::Error or give
// triangles whose indices are in range and whose vertices are finite. Any other exception, crash
// or sanitizer report is a finding. Built by tests/data/tiles (fuzz/driver.cc, ctest
// fuzz_tile_content) and, with clang, as a libFuzzer target.
#include <unistd.h>

#include <cstdint>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include "data/core/check.h"
#include "data/core/fs.h"
#include "data/tiles/tileset.h"
#include "data/tiles/writer.h"

namespace {

const rim::EnuFrame& Area() {
  static const rim::EnuFrame area(rim::Geodetic{46.5, 6.6, 400});
  return area;
}

std::string TempFile() {
  return (std::filesystem::temp_directory_path() /
          ("rim-tile-fuzz-" + std::to_string(::getpid()) + ".b3dm"))
      .string();
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string path = TempFile();
  {
    std::ofstream out(path, std::ios::binary | std::ios::trunc);
    out.write(reinterpret_cast<const char*>(data), static_cast<std::streamsize>(size));
  }
  rim::Mesh mesh;
  mesh.area = Area();
  try {
    rim::AppendTileContent(path, Area().ecef_from_enu().Matrix4(), &mesh, nullptr);
    for (const auto& f : mesh.faces)
      for (int k = 0; k < 3; ++k)
        if (f[k] < 0 || f[k] >= static_cast<int>(mesh.vertices.size())) __builtin_trap();
    for (const auto& v : mesh.vertices)
      if (!v.allFinite()) __builtin_trap();
    if (!mesh.uvs.empty() && mesh.uvs.size() != mesh.vertices.size()) __builtin_trap();
    if (!mesh.colors.empty() && mesh.colors.size() != mesh.vertices.size()) __builtin_trap();
  } catch (const rim::Error&) {
  }
  return 0;
}

// Seeds: the tiles rim scene --tileset-out writes for a small textured square (b3dm and glb,
// Draco and plain).
std::vector<std::string> RimFuzzSeeds() {
  rim::Mesh m;
  m.area = Area();
  m.vertices = {{-5, -5, 0}, {5, -5, 0}, {5, 5, 1}, {-5, 5, 1}};
  m.uvs = {{0, 0}, {1, 0}, {1, 1}, {0, 1}};
  m.colors = {{1, 1, 1}, {1, 0.5f, 1}, {1, 1, 0.5f}, {0.5f, 1, 1}};
  rim::Texture t;
  t.width = t.height = 4;
  t.rgb.assign(48, 128);
  m.textures.push_back(t);
  m.faces = {{0, 1, 2}, {0, 2, 3}};
  const int mat = m.AddMaterial({"ground", {1, 1, 1}, 0, true});
  m.face_material = {mat, mat};
  std::vector<std::string> seeds;
  const std::string dir =
      (std::filesystem::temp_directory_path() / ("rim-tile-seeds-" + std::to_string(::getpid())))
          .string();
  for (const char* format : {"b3dm", "glb"})
    for (bool draco : {true, false}) {
      rim::TilesetWriteOptions o;
      o.grid = 1;
      o.format = format;
      o.draco = draco;
      rim::WriteTileset(m, dir, o);
      seeds.push_back(rim::ReadFileToString(dir + "/tiles/0_0." + format));
    }
  std::filesystem::remove_all(dir);
  return seeds;
}
