// Mesh loading on small analytic files written by the test (OBJ+MTL+PNG, PLY, glTF), georeferences,
// error messages, texture lookups and the OBJ round trip.
#include <gtest/gtest.h>

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include <cmath>
#include <fstream>

#include "data/core/check.h"
#include "data/mesh/load.h"
#include "data/mesh/mesh.h"
#include "tests/test_util.h"

namespace rim {
namespace {

void Write(const std::string& path, const std::string& text) {
  std::ofstream(path, std::ios::binary) << text;
}

using test::ErrorOf;

const Geodetic kOrigin{46.52, 6.57, 400.0};

void WriteGeoref(const std::string& path) {
  Georeference g;
  g.origin = kOrigin;
  g.WriteJsonFile(path);
}

// A 10 m x 10 m quad at z = 2 with a 2x2 texture: red, green (top row), blue, white (bottom row).
void WriteTexturedQuad(const std::string& dir, bool with_texture_file) {
  Write(dir + "/quad.obj",
        "mtllib quad.mtl\n"
        "v 0 0 2\nv 10 0 2\nv 10 10 2\nv 0 10 2\n"
        "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n"
        "usemtl tex\nf 1/1 2/2 3/3\nf 1/1 3/3 4/4\n");
  Write(dir + "/quad.mtl", "newmtl tex\nKd 0.2 0.4 0.6\nmap_Kd quad.png\n");
  if (with_texture_file) {
    cv::Mat bgr(2, 2, CV_8UC3);
    bgr.at<cv::Vec3b>(0, 0) = {0, 0, 255};
    bgr.at<cv::Vec3b>(0, 1) = {0, 255, 0};
    bgr.at<cv::Vec3b>(1, 0) = {255, 0, 0};
    bgr.at<cv::Vec3b>(1, 1) = {255, 255, 255};
    cv::imwrite(dir + "/quad.png", bgr);
  }
  WriteGeoref(dir + "/quad.georef.json");
}

TEST(Texture, BilinearWithRepeat) {
  Texture t;
  t.width = 2;
  t.height = 1;
  t.rgb = {0, 0, 0, 255, 255, 255};
  // Texel centres at u = 0.25 and 0.75.
  EXPECT_NEAR(t.Sample(0.25f, 0.5f).x(), 0.0f, 1e-6);
  EXPECT_NEAR(t.Sample(0.75f, 0.5f).x(), 1.0f, 1e-6);
  EXPECT_NEAR(t.Sample(0.5f, 0.5f).x(), 0.5f, 1e-6);
  // Wrap: u = 0 is halfway between the last and the first texel.
  EXPECT_NEAR(t.Sample(0.0f, 0.5f).x(), 0.5f, 1e-6);
  EXPECT_NEAR(t.Sample(1.75f, 0.5f).x(), 1.0f, 1e-6);
}

TEST(LoadMesh, ObjWithMtlAndTexture) {
  const std::string dir = test::MakeTempDir("mesh-obj");
  WriteTexturedQuad(dir, true);
  const Mesh m = LoadMesh(dir + "/quad.obj");
  ASSERT_EQ(m.faces.size(), 2u);
  ASSERT_EQ(m.textures.size(), 1u);
  EXPECT_NEAR(m.area.origin().lat_deg, kOrigin.lat_deg, 1e-12);
  const Eigen::AlignedBox3f box = m.Bounds();
  EXPECT_NEAR(box.min().x(), 0, 1e-5);
  EXPECT_NEAR(box.max().y(), 10, 1e-5);
  EXPECT_NEAR(box.min().z(), 2, 1e-5);
  EXPECT_NEAR(box.max().z(), 2, 1e-5);
  const Material& mat = m.materials[m.face_material[0]];
  ASSERT_EQ(mat.texture, 0);
  const Texture& t = m.textures[0];
  // uv (0.25, 0.75) is the top-left texel: red.
  const Eigen::Vector3f red = t.Sample(0.25f, 0.75f), blue = t.Sample(0.25f, 0.25f);
  EXPECT_NEAR(red.x(), 1.0f, 1e-6);
  EXPECT_NEAR(red.z(), 0.0f, 1e-6);
  EXPECT_NEAR(blue.z(), 1.0f, 1e-6);
  EXPECT_NEAR(blue.x(), 0.0f, 1e-6);
  // The vertex at (10, 10) has uv (1, 1).
  for (size_t i = 0; i < m.vertices.size(); ++i) {
    if ((m.vertices[i] - Eigen::Vector3f(10, 10, 2)).norm() < 1e-5) {
      EXPECT_NEAR(m.uvs[i].x(), 1, 1e-6);
      EXPECT_NEAR(m.uvs[i].y(), 1, 1e-6);
    }
  }
}

TEST(LoadMesh, MissingTextureFallsBackToMaterialColour) {
  const std::string dir = test::MakeTempDir("mesh-notex");
  WriteTexturedQuad(dir, false);
  const Mesh m = LoadMesh(dir + "/quad.obj");
  const Material& mat = m.materials[m.face_material[0]];
  EXPECT_EQ(mat.texture, -1);
  EXPECT_NEAR(mat.color.y(), 0.4f, 1e-6);
}

TEST(LoadMesh, PlyWithVertexColours) {
  const std::string dir = test::MakeTempDir("mesh-ply");
  Write(dir + "/tri.ply",
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty "
        "float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\nelement face 1\n"
        "property list uchar int vertex_indices\nend_header\n"
        "0 0 0 255 0 0\n4 0 0 0 255 0\n0 4 1 0 0 255\n3 0 1 2\n");
  Georeference g;
  g.origin = kOrigin;
  const Mesh m = LoadMesh(dir + "/tri.ply", g);
  ASSERT_EQ(m.faces.size(), 1u);
  ASSERT_EQ(m.colors.size(), 3u);
  const Material& mat = m.materials[m.face_material[0]];
  EXPECT_TRUE(mat.vertex_colors);
  EXPECT_EQ(mat.color, Eigen::Vector3f::Ones());
  for (size_t i = 0; i < 3; ++i) {
    if (m.vertices[i].z() > 0.5f) {
      EXPECT_NEAR(m.colors[i].z(), 1.0f, 1e-6);
    }
    if (m.vertices[i].x() > 2) {
      EXPECT_NEAR(m.colors[i].y(), 1.0f, 1e-6);
    }
  }
}

std::string Base64(const std::string& in) {
  static const char* k = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
  std::string out;
  size_t i = 0;
  for (; i + 2 < in.size(); i += 3) {
    const uint32_t v = (uint8_t(in[i]) << 16) | (uint8_t(in[i + 1]) << 8) | uint8_t(in[i + 2]);
    out += {k[v >> 18], k[(v >> 12) & 63], k[(v >> 6) & 63], k[v & 63]};
  }
  if (i + 1 == in.size()) {
    const uint32_t v = uint8_t(in[i]) << 16;
    out += {k[v >> 18], k[(v >> 12) & 63], '=', '='};
  } else if (i + 2 == in.size()) {
    const uint32_t v = (uint8_t(in[i]) << 16) | (uint8_t(in[i + 1]) << 8);
    out += {k[v >> 18], k[(v >> 12) & 63], k[(v >> 6) & 63], '='};
  }
  return out;
}

// A glTF triangle in glTF's y-up axes: (0, 5, 0) is 5 m up, (0, 0, -3) is 3 m north.
void WriteGltf(const std::string& path) {
  const float pos[9] = {0, 5, 0, 2, 0, 0, 0, 0, -3};
  const uint16_t idx[4] = {0, 1, 2, 0};
  std::string bin(reinterpret_cast<const char*>(pos), sizeof(pos));
  bin += std::string(reinterpret_cast<const char*>(idx), sizeof(idx));
  Write(path, R"({"asset":{"version":"2.0"},"scene":0,"scenes":[{"nodes":[0]}],"nodes":[{"mesh":0}],
"meshes":[{"primitives":[{"attributes":{"POSITION":0},"indices":1}]}],
"buffers":[{"byteLength":44,"uri":"data:application/octet-stream;base64,)" +
                  Base64(bin) + R"("}],
"bufferViews":[{"buffer":0,"byteOffset":0,"byteLength":36},{"buffer":0,"byteOffset":36,"byteLength":6}],
"accessors":[{"bufferView":0,"componentType":5126,"count":3,"type":"VEC3","min":[0,0,-3],"max":[2,5,0]},
{"bufferView":1,"componentType":5123,"count":3,"type":"SCALAR"}]})");
}

TEST(LoadMesh, GltfIsYUp) {
  const std::string dir = test::MakeTempDir("mesh-gltf");
  WriteGltf(dir + "/tri.gltf");
  Georeference g;
  g.origin = kOrigin;
  const Mesh m = LoadMesh(dir + "/tri.gltf", g);
  ASSERT_EQ(m.faces.size(), 1u);
  bool up = false, north = false, east = false;
  for (const auto& v : m.vertices) {
    up |= (v - Eigen::Vector3f(0, 0, 5)).norm() < 1e-5;
    north |= (v - Eigen::Vector3f(0, 3, 0)).norm() < 1e-5;
    east |= (v - Eigen::Vector3f(2, 0, 0)).norm() < 1e-5;
  }
  EXPECT_TRUE(up && north && east);
  // Forcing z-up keeps the raw coordinates.
  g.up_axis = UpAxis::kZ;
  const Mesh raw = LoadMesh(dir + "/tri.gltf", g);
  EXPECT_NEAR(raw.Bounds().max().y(), 5, 1e-5);
}

TEST(LoadMesh, LocalToEcefTransform) {
  const std::string dir = test::MakeTempDir("mesh-ecef");
  Write(dir + "/box.obj", "v -5 -5 0\nv 5 -5 0\nv 5 5 10\nv -5 5 10\nf 1 2 3\nf 1 3 4\n");
  const EnuFrame frame(kOrigin);
  Georeference g;
  g.local_to_ecef = frame.ecef_from_enu().Matrix4();
  g.origin = kOrigin;
  Mesh m = LoadMesh(dir + "/box.obj", g);
  EXPECT_NEAR((m.vertices[2] - Eigen::Vector3f(5, 5, 10)).norm(), 0, 1e-4);
  // Without an origin the area is centred on the bounding box: (0, 0, 5) above the origin.
  g.origin.reset();
  m = LoadMesh(dir + "/box.obj", g);
  EXPECT_NEAR(m.area.origin().h_m, kOrigin.h_m + 5, 1e-6);
  EXPECT_NEAR((m.vertices[2] - Eigen::Vector3f(5, 5, 5)).norm(), 0, 1e-4);
  // Same point in ECEF either way (double origin + float offset).
  const Eigen::Vector3d p = m.area.EnuToEcef(m.vertices[2].cast<double>());
  EXPECT_NEAR((p - frame.EnuToEcef({5, 5, 10})).norm(), 0, 1e-4);
}

TEST(LoadMesh, ErrorsNameTheFile) {
  const std::string dir = test::MakeTempDir("mesh-bad");
  Georeference g;
  g.origin = kOrigin;
  Write(dir + "/nofaces.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\n");
  std::string e = ErrorOf([&] { LoadMesh(dir + "/nofaces.obj", g); });
  EXPECT_NE(e.find("nofaces.obj"), std::string::npos) << e;
  Write(dir + "/nan.obj", "v 0 0 nan\nv 1 0 0\nv 0 1 0\nf 1 2 3\n");
  e = ErrorOf([&] { LoadMesh(dir + "/nan.obj", g); });
  EXPECT_NE(e.find("nan.obj"), std::string::npos) << e;
  EXPECT_NE(e.find("not finite"), std::string::npos) << e;
  Write(dir + "/mesh.xyzzy", "hello");
  e = ErrorOf([&] { LoadMesh(dir + "/mesh.xyzzy", g); });
  EXPECT_NE(e.find("unsupported format"), std::string::npos) << e;
  EXPECT_NE(e.find("mesh.xyzzy"), std::string::npos) << e;
  e = ErrorOf([&] { LoadMesh(dir + "/absent.obj", g); });
  EXPECT_NE(e.find("absent.obj"), std::string::npos) << e;
  Write(dir + "/nogeo.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n");
  e = ErrorOf([&] { LoadMesh(dir + "/nogeo.obj"); });
  EXPECT_NE(e.find("georeference"), std::string::npos) << e;
  Mesh bad;
  bad.vertices = {{0, 0, 0}, {1, 0, NAN}, {0, 1, 0}};
  bad.faces = {{0, 1, 2}};
  bad.face_material = {0};
  bad.materials = {Material{}};
  e = ErrorOf([&] { bad.Check("in-memory.obj"); });
  EXPECT_NE(e.find("vertex 1"), std::string::npos) << e;
}

}  // namespace
}  // namespace rim
