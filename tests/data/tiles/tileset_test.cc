// 3D Tiles: the synthetic world written as a tileset renders like the mesh (coordinate maps to
// under 1 cm), Draco and plain tiles agree, the level-of-detail rule picks the planted level,
// external tilesets, region volumes, and the bad inputs of issue 34.
#include <gtest/gtest.h>

#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <set>
#include <tuple>

#include "data/core/check.h"
#include "data/core/fs.h"
#include "data/geo/attitude.h"
#include "data/mesh/world.h"
#include "data/render/renderer.h"
#include "data/tiles/tileset.h"
#include "data/tiles/writer.h"
#include "tests/test_util.h"

namespace rim {
namespace {
namespace fs = std::filesystem;
using json = nlohmann::json;
using test::ErrorOf;

WorldOptions SmallWorld() {
  WorldOptions o = WorldPreset("urban");
  o.size_m = 120;
  o.texel_m = 0.5;
  return o;
}

// Largest ECEF difference over pixels valid in both views, and the fraction valid in only one.
struct MapDiff {
  double max_m = 0;
  double only_one = 0;
  double mean_rgb = 0;
};
MapDiff Compare(const Mesh& a, const Mesh& b, const PinholeCamera& cam, const Rigid3d& pose) {
  const Renderer ra(a, 1), rb(b, 1);
  const RenderedView va = ra.Render(cam, pose), vb = rb.Render(cam, pose);
  MapDiff d;
  int64_t both = 0, one = 0;
  double rgb = 0;
  for (int i = 0; i < cam.width * cam.height; ++i) {
    const bool x = std::isfinite(va.depth[i]), y = std::isfinite(vb.depth[i]);
    if (x != y) ++one;
    if (!x || !y) continue;
    ++both;
    const Eigen::Vector3d pa =
        a.area.origin_ecef() + Eigen::Vector3d(va.xyz[3 * i], va.xyz[3 * i + 1], va.xyz[3 * i + 2]);
    const Eigen::Vector3d pb =
        b.area.origin_ecef() + Eigen::Vector3d(vb.xyz[3 * i], vb.xyz[3 * i + 1], vb.xyz[3 * i + 2]);
    d.max_m = std::max(d.max_m, (pa - pb).norm());
    for (int k = 0; k < 3; ++k) rgb += std::abs(va.rgb[3 * i + k] - vb.rgb[3 * i + k]);
  }
  EXPECT_GT(both, cam.width * cam.height / 20);  // oblique views also see past the small world
  d.only_one = static_cast<double>(one) / (cam.width * cam.height);
  d.mean_rgb = rgb / (3.0 * std::max<int64_t>(both, 1));
  return d;
}

std::vector<Rigid3d> Poses(const EnuFrame& area) {
  std::vector<Rigid3d> out;
  for (const auto& [x, y, ypr] : {std::tuple{0.0, 0.0, YawPitchRoll{0, -90, 0}},
                                  std::tuple{-10.0, 5.0, YawPitchRoll{30, -80, 2}},
                                  std::tuple{10.0, -10.0, YawPitchRoll{-140, -75, 0}}})
    out.push_back(EcefFromCamPose(area.EnuToGeodetic({x, y, 130}), ypr));
  return out;
}

TEST(Tileset, SyntheticWorldRendersLikeTheMeshToUnder1cm) {
  const std::string dir = test::MakeTempDir("tileset_world");
  const Mesh world = MakeSyntheticWorld(SmallWorld());
  const TilesetWriteReport rep = WriteTileset(world, dir);
  EXPECT_EQ(rep.tiles, 5);  // coarse root + 2 x 2
  Tileset ts = Tileset::Open(dir + "/tileset.json");
  // The default origin is the root volume's centre, which the writer puts on the mesh's origin.
  const Geodetic o = ts.area().origin(), w = SmallWorld().origin;
  EXPECT_NEAR(o.lat_deg, w.lat_deg, 1e-9);
  EXPECT_NEAR(o.lon_deg, w.lon_deg, 1e-9);
  EXPECT_NEAR(o.h_m, w.h_m, 1e-4);
  TilesetLoadStats stats;
  const Mesh tiles = ts.Load({}, &stats);
  EXPECT_EQ(stats.tiles_selected, 4);  // the leaves replace the root
  EXPECT_EQ(tiles.faces.size(), world.faces.size());
  const PinholeCamera cam = PinholeCamera::FromHorizontalFov(96, 72, 60.0);
  for (const Rigid3d& pose : Poses(world.area)) {
    const MapDiff d = Compare(world, tiles, cam, pose);
    std::cout << "mesh vs tileset: max " << d.max_m * 1000 << " mm, valid in one only "
              << d.only_one * 100 << " %, mean |RGB| " << d.mean_rgb << "\n";
    EXPECT_LT(d.max_m, 0.01);
    EXPECT_LT(d.only_one, 0.005);
    EXPECT_LT(d.mean_rgb, 6.0);  // JPEG textures at quality 95
  }
}

TEST(Tileset, DracoPlainB3dmAndGlbTilesGiveTheSameMap) {
  const Mesh world = MakeSyntheticWorld(SmallWorld());
  const std::string a = test::MakeTempDir("tileset_draco"), b = test::MakeTempDir("tileset_plain"),
                    c = test::MakeTempDir("tileset_glb");
  TilesetWriteOptions plain;
  plain.draco = false;
  TilesetWriteOptions glb;
  glb.format = "glb";
  glb.grid = 3;
  WriteTileset(world, a);
  WriteTileset(world, b, plain);
  WriteTileset(world, c, glb);
  EXPECT_LT(FileSize(a + "/tiles/0_0.b3dm"), FileSize(b + "/tiles/0_0.b3dm"));  // compressed
  const Mesh ma = Tileset::Open(a + "/tileset.json").Load({});
  const Mesh mb = Tileset::Open(b + "/tileset.json").Load({});
  const Mesh mc = Tileset::Open(c + "/tileset.json").Load({});
  const PinholeCamera cam = PinholeCamera::FromHorizontalFov(80, 60, 60.0);
  for (const Rigid3d& pose : Poses(world.area)) {
    EXPECT_LT(Compare(ma, mb, cam, pose).max_m, 0.01);
    EXPECT_LT(Compare(mb, mc, cam, pose).max_m, 0.01);
    // Same textures, same JPEG bytes where both embed them: colours agree closely.
    EXPECT_LT(Compare(ma, mb, cam, pose).mean_rgb, 1.0);
  }
}

// A flat square (side 2 h at height z) in the area frame, one "ground" material, uv over [0, 1].
Mesh Square(const EnuFrame& area, double h, float z, const Eigen::Vector3f& color) {
  Mesh m;
  m.area = area;
  m.vertices = {{float(-h), float(-h), z},
                {float(h), float(-h), z},
                {float(h), float(h), z},
                {float(-h), float(h), z}};
  m.faces = {{0, 1, 2}, {0, 2, 3}};
  m.face_material = {m.AddMaterial({"ground", color, -1, false})};
  m.face_material.push_back(0);
  return m;
}

// Writes `mesh` as a one-leaf tileset in `dir` and returns the leaf's content path.
std::string Leaf(const Mesh& mesh, const std::string& dir) {
  TilesetWriteOptions o;
  o.grid = 1;
  WriteTileset(mesh, dir, o);
  return dir + "/tiles/0_0.b3dm";
}

std::vector<double> ColumnMajor(const Eigen::Matrix4d& m) {
  std::vector<double> v;
  for (int c = 0; c < 4; ++c)
    for (int r = 0; r < 4; ++r) v.push_back(m(r, c));
  return v;
}

json Box(double cx, double cy, double cz, double hx, double hy, double hz) {
  return {{"box", {cx, cy, cz, hx, 0, 0, 0, hy, 0, 0, 0, hz}}};
}

void WriteJson(const std::string& path, const json& j) { std::ofstream(path) << j.dump(1); }

// Two levels: a coarse root at z = 0 (error 100 m) and a fine child at z = 5, contents told apart
// by height. With focal 100 px and max_sse 16 the root suffices from a distance of 625 m.
struct Planted {
  std::string path;
  EnuFrame area{Geodetic{46.5, 6.6, 400}};
  explicit Planted(const std::string& refine = "REPLACE",
                   const std::string& dir = test::MakeTempDir("tiles_planted")) {
    const std::string coarse = Leaf(Square(area, 50, 0, {1, 0, 0}), dir + "/coarse");
    const std::string fine = Leaf(Square(area, 50, 5, {0, 1, 0}), dir + "/fine");
    const std::string far = Leaf(Square(area, 10, 5, {0, 0, 1}), dir + "/far");
    json far_tile = {{"boundingVolume", Box(0, 0, 5, 10, 10, 1)},
                     {"geometricError", 0},
                     {"content", {{"uri", "far/tiles/0_0.b3dm"}}},
                     {"transform", ColumnMajor([] {
                        Eigen::Matrix4d t = Eigen::Matrix4d::Identity();
                        t(0, 3) = 1000;  // 1 km east of the others
                        return t;
                      }())}};
    json root = {{"boundingVolume", Box(0, 0, 2.5, 50, 50, 3)},
                 {"geometricError", 100},
                 {"refine", refine},
                 {"transform", ColumnMajor(area.ecef_from_enu().Matrix4())},
                 {"content", {{"uri", "coarse/tiles/0_0.b3dm"}}},
                 {"children",
                  {{{"boundingVolume", Box(0, 0, 5, 50, 50, 1)},
                    {"geometricError", 0},
                    {"content", {{"uri", "fine/tiles/0_0.b3dm"}}}},
                   far_tile}}};
    path = dir + "/tileset.json";
    WriteJson(path, {{"asset", {{"version", "1.0"}}}, {"geometricError", 200}, {"root", root}});
  }
};

std::set<float> Heights(const Mesh& m) {
  std::set<float> z;
  for (const auto& v : m.vertices) z.insert(std::round(v.z() * 100) / 100);
  return z;
}

TEST(Tileset, LevelOfDetailRulePicksThePlantedLevel) {
  Planted p;
  Tileset ts = Tileset::Open(p.path, p.area.origin());
  LodRequest r;
  r.focal_px = 100;
  r.max_sse = 16;
  r.area = Eigen::AlignedBox2d(Eigen::Vector2d(-60, -60), Eigen::Vector2d(60, 60));
  // Distance = view height - top of the root volume (5.5 m).
  r.min_view_z = 5.5 + 650;  // SSE 15.4 px: the root is enough
  EXPECT_EQ(Heights(ts.Load(r)), (std::set<float>{0.f}));
  r.min_view_z = 5.5 + 600;  // SSE 16.7 px: refined, the child replaces the root
  EXPECT_EQ(Heights(ts.Load(r)), (std::set<float>{5.f}));
  EXPECT_EQ(ts.Select(r).size(), 1u);  // the far child is outside the area: not selected
  r.max_sse = 17;                      // a looser bound keeps the root
  EXPECT_EQ(Heights(ts.Load(r)), (std::set<float>{0.f}));
  // No area: the far child (1 km east) is read too.
  r.area.reset();
  r.max_sse = 16;
  EXPECT_EQ(ts.Select(r).size(), 2u);
  // ADD refinement keeps the parent's content with the children's.
  Planted add("add");
  Tileset ta = Tileset::Open(add.path, add.area.origin());
  r.area = Eigen::AlignedBox2d(Eigen::Vector2d(-60, -60), Eigen::Vector2d(60, 60));
  r.min_view_z = 5.5 + 600;
  EXPECT_EQ(Heights(ta.Load(r)), (std::set<float>{0.f, 5.f}));
}

TEST(Tileset, WorldLevelOfDetailFromTheViewsAltitude) {
  const std::string dir = test::MakeTempDir("tileset_lod");
  const TilesetWriteReport rep = WriteTileset(MakeSyntheticWorld(SmallWorld()), dir);
  Tileset ts = Tileset::Open(dir + "/tileset.json");
  LodRequest r;
  r.focal_px = 194;  // 224 px at 60 degrees
  r.min_view_z = 160;
  EXPECT_EQ(ts.Select(r).size(), 4u);  // the demo's views need the leaves
  r.min_view_z = rep.root_geometric_error * 194 / 16 + ts.RootBounds().max().z() + 10;
  EXPECT_EQ(ts.Select(r).size(), 1u);  // from high enough the coarse root suffices
}

TEST(Tileset, ExternalTilesetsAndCycles) {
  const std::string dir = test::MakeTempDir("tiles_external");
  const EnuFrame area(Geodetic{46.5, 6.6, 400});
  Leaf(Square(area, 20, 3, {1, 1, 1}), dir + "/sub");
  // The outer tileset's root links sub/inner.json; the inner tileset's content is relative to it.
  WriteJson(dir + "/sub/inner.json", {{"asset", {{"version", "1.1"}}},
                                      {"geometricError", 10},
                                      {"root",
                                       {{"boundingVolume", Box(0, 0, 3, 20, 20, 1)},
                                        {"geometricError", 0},
                                        {"content", {{"uri", "tiles/0_0.b3dm"}}}}}});
  WriteJson(dir + "/tileset.json", {{"asset", {{"version", "1.1"}}},
                                    {"geometricError", 10},
                                    {"root",
                                     {{"boundingVolume", Box(0, 0, 3, 20, 20, 1)},
                                      {"geometricError", 10},
                                      {"transform", ColumnMajor(area.ecef_from_enu().Matrix4())},
                                      {"contents", {{{"uri", "sub/inner.json"}}}}}}});
  Tileset ts = Tileset::Open(dir + "/tileset.json", area.origin());
  const Mesh m = ts.Load({});
  EXPECT_EQ(m.faces.size(), 2u);
  EXPECT_NEAR(m.vertices[0].z(), 3.0, 1e-3);
  // A cycle: inner.json links the outer tileset back.
  json inner = json::parse(ReadFileToString(dir + "/sub/inner.json"));
  inner["root"]["children"] = {{{"boundingVolume", Box(0, 0, 3, 20, 20, 1)},
                                {"geometricError", 0},
                                {"content", {{"uri", "../tileset.json"}}}}};
  inner["root"]["geometricError"] = 5;
  WriteJson(dir + "/sub/inner.json", inner);
  Tileset tc = Tileset::Open(dir + "/tileset.json");
  const std::string err = ErrorOf([&] { tc.Load({}); });
  EXPECT_NE(err.find("cycle"), std::string::npos) << err;
  EXPECT_NE(err.find("tileset.json"), std::string::npos) << err;
}

TEST(Tileset, RegionVolumeGivesTheDefaultOrigin) {
  const std::string dir = test::MakeTempDir("tiles_region");
  const double d = M_PI / 180;
  WriteJson(dir + "/tileset.json",
            {{"asset", {{"version", "1.0"}}},
             {"geometricError", 10},
             {"root",
              {{"boundingVolume", {{"region", {6.5 * d, 46.4 * d, 6.7 * d, 46.6 * d, 380, 500}}}},
               {"geometricError", 0},
               {"content", {{"uri", "none.b3dm"}}}}}});
  Tileset ts = Tileset::Open(dir + "/tileset.json");
  EXPECT_NEAR(ts.area().origin().lat_deg, 46.5, 1e-9);
  EXPECT_NEAR(ts.area().origin().lon_deg, 6.6, 1e-9);
  EXPECT_NEAR(ts.area().origin().h_m, 380, 1e-6);
  // The region spans 0.2 degrees of longitude at 46.5 N: about 15.3 km east-west.
  EXPECT_NEAR(ts.RootBounds().max().x() - ts.RootBounds().min().x(), 15300, 200);
  // Its only content is missing: one warning, then "no triangles".
  const std::string err = ErrorOf([&] { ts.Load({}); });
  EXPECT_NE(err.find("no triangles"), std::string::npos) << err;
}

TEST(Tileset, BadInputsNameTheFile) {
  Planted p;
  const fs::path dir = fs::path(p.path).parent_path();
  // A truncated b3dm.
  const std::string fine = (dir / "fine/tiles/0_0.b3dm").string();
  const std::string bytes = ReadFileToString(fine);
  WriteFileAtomic(fine, bytes.substr(0, bytes.size() / 2));
  std::string err = ErrorOf([&] { Tileset::Open(p.path, p.area.origin()).Load({}); });
  EXPECT_NE(err.find("0_0.b3dm"), std::string::npos) << err;
  EXPECT_NE(err.find("truncated"), std::string::npos) << err;
  // A Draco buffer that does not decode: scramble the middle of the compressed bytes.
  std::string broken = bytes;
  const size_t glb = broken.find("glTF");
  ASSERT_NE(glb, std::string::npos);
  const size_t bin = broken.find("BIN", glb);
  ASSERT_NE(bin, std::string::npos);
  for (size_t i = bin + 4; i < broken.size(); ++i) broken[i] = static_cast<char>(0xA5 ^ i);
  WriteFileAtomic(fine, broken);
  err = ErrorOf([&] { Tileset::Open(p.path, p.area.origin()).Load({}); });
  EXPECT_NE(err.find("0_0.b3dm"), std::string::npos) << err;
  EXPECT_NE(err.find("Draco"), std::string::npos) << err;
  // A missing child content: counted and skipped, the rest loads.
  fs::remove(fine);
  TilesetLoadStats stats;
  Tileset ts = Tileset::Open(p.path, p.area.origin());
  const Mesh m = ts.Load({}, &stats);
  EXPECT_EQ(stats.missing_contents, 1);
  EXPECT_EQ(m.faces.size(), 2u);  // the far tile
  // A point cloud is skipped and counted.
  WriteFileAtomic(fine, std::string("pnts") + std::string(24, '\0'));
  TilesetLoadStats s2;
  Tileset::Open(p.path, p.area.origin()).Load({}, &s2);
  EXPECT_EQ(s2.skipped["point clouds (pnts)"], 1);
  // A NaN in a transform.
  json j = json::parse(ReadFileToString(p.path));
  j["root"]["transform"][12] = "NaN";
  WriteJson(p.path, j);
  err = ErrorOf([&] { Tileset::Open(p.path); });
  EXPECT_NE(err.find("tileset.json"), std::string::npos) << err;
  EXPECT_NE(err.find("transform"), std::string::npos) << err;
  // A tileset that does not meet the requested area.
  Planted q;
  LodRequest away;
  away.area = Eigen::AlignedBox2d(Eigen::Vector2d(5000, 5000), Eigen::Vector2d(5100, 5100));
  err = ErrorOf([&] { Tileset::Open(q.path, q.area.origin()).Load(away); });
  EXPECT_NE(err.find("no tile meets"), std::string::npos) << err;
  // Not JSON; no root.
  WriteFileAtomic(q.path, "{ not json");
  EXPECT_NE(ErrorOf([&] { Tileset::Open(q.path); }).find("not valid JSON"), std::string::npos);
  WriteFileAtomic(q.path, "{\"asset\": {\"version\": \"1.0\"}}");
  EXPECT_NE(ErrorOf([&] { Tileset::Open(q.path); }).find("no root"), std::string::npos);
}

}  // namespace
}  // namespace rim

namespace rim {
namespace {

TEST(Tileset, LodForViewsCoversWhatTheViewsSee) {
  const EnuFrame area(Geodetic{46.5, 6.6, 400});
  const PinholeCamera cam = PinholeCamera::FromFocal(200, 100, 100);  // corner ray: atan(1.118)
  const Rigid3d nadir = EcefFromCamPose(area.EnuToGeodetic({10, -20, 100}), {0, -90, 0});
  LodRequest r = LodForViews(area, -10, {nadir}, cam, 16);
  EXPECT_DOUBLE_EQ(r.focal_px, 100);
  EXPECT_NEAR(r.min_view_z, 100, 1e-6);
  const double reach = 110 * std::hypot(1.0, 0.5);  // height above ground x tan(corner angle)
  ASSERT_TRUE(r.area.has_value());
  EXPECT_NEAR(r.area->min().x(), 10 - reach, 1e-2);  // the local vertical tilts 3.5 urad
  EXPECT_NEAR(r.area->max().y(), -20 + reach, 1e-2);
  // A view near the horizon reaches at most 80 degrees from nadir.
  const Rigid3d oblique = EcefFromCamPose(area.EnuToGeodetic({0, 0, 50}), {0, -5, 0});
  r = LodForViews(area, 0, {nadir, oblique}, cam, 16);
  EXPECT_NEAR(r.min_view_z, 50, 1e-6);
  EXPECT_NEAR(r.area->max().x(), 50 * std::tan(80 * M_PI / 180), 1e-3);
}

}  // namespace
}  // namespace rim

namespace rim {
namespace {

// A hand-made glb: quantized positions (KHR_mesh_quantization: uint16, not normalized) and
// texture coordinates (uint8, normalized), CESIUM_RTC, a node translation, a WebP texture with
// KHR_texture_transform, and a triangle strip.
TEST(Tileset, QuantizedWebpTextureTransformAndRtc) {
  const std::string dir = test::MakeTempDir("tiles_glb");
  const uint16_t pos[4][3] = {{0, 0, 0}, {10, 0, 0}, {0, 0, 20}, {10, 0, 20}};  // y-up: z is -north
  const uint8_t uv[4][2] = {{0, 0}, {255, 0}, {0, 255}, {255, 255}};
  std::string bin(reinterpret_cast<const char*>(pos), sizeof(pos));
  bin.append(reinterpret_cast<const char*>(uv), sizeof(uv));
  while (bin.size() % 4) bin.push_back('\0');
  cv::Mat img(2, 2, CV_8UC3, cv::Scalar(0, 0, 255));  // BGR red
  std::vector<uchar> webp;
  ASSERT_TRUE(cv::imencode(".webp", img, webp, {cv::IMWRITE_WEBP_QUALITY, 101}));
  const size_t img_at = bin.size();
  bin.append(webp.begin(), webp.end());
  while (bin.size() % 4) bin.push_back('\0');
  json doc = {
      {"asset", {{"version", "2.0"}}},
      {"extensionsUsed", {"KHR_mesh_quantization", "KHR_texture_transform", "CESIUM_RTC"}},
      {"extensionsRequired", {"KHR_mesh_quantization"}},
      {"extensions", {{"CESIUM_RTC", {{"center", {100.0, 200.0, 5.0}}}}}},
      {"buffers", {{{"byteLength", bin.size()}}}},
      {"bufferViews",
       {{{"buffer", 0}, {"byteOffset", 0}, {"byteLength", sizeof(pos)}},
        {{"buffer", 0}, {"byteOffset", sizeof(pos)}, {"byteLength", sizeof(uv)}},
        {{"buffer", 0}, {"byteOffset", img_at}, {"byteLength", webp.size()}}}},
      {"accessors",
       {{{"bufferView", 0},
         {"componentType", 5123},
         {"count", 4},
         {"type", "VEC3"},
         {"min", {0, 0, 0}},
         {"max", {10, 0, 20}}},
        {{"bufferView", 1},
         {"componentType", 5121},
         {"normalized", true},
         {"count", 4},
         {"type", "VEC2"}}}},
      {"images", {{{"bufferView", 2}, {"mimeType", "image/webp"}}}},
      {"textures", {{{"source", 0}}}},
      {"materials",
       {{{"pbrMetallicRoughness",
          {{"baseColorTexture",
            {{"index", 0},
             {"extensions",
              {{"KHR_texture_transform", {{"offset", {0.25, 0.0}}, {"scale", {0.5, 1.0}}}}}}}}}}}}},
      {"meshes",
       {{{"primitives",
          {{{"attributes", {{"POSITION", 0}, {"TEXCOORD_0", 1}}},
            {"material", 0},
            {"mode", 5}}}}}}},
      {"nodes", {{{"mesh", 0}, {"translation", {1.0, 2.0, 3.0}}}}},
      {"scenes", {{{"nodes", {0}}}}},
      {"scene", 0}};
  std::string js = doc.dump();
  while (js.size() % 4) js.push_back(' ');
  std::string glb = "glTF";
  auto u32 = [&glb](uint32_t v) { glb.append(reinterpret_cast<const char*>(&v), 4); };
  u32(2);
  u32(static_cast<uint32_t>(28 + js.size() + bin.size()));
  u32(static_cast<uint32_t>(js.size()));
  glb += "JSON" + js;
  u32(static_cast<uint32_t>(bin.size()));
  glb += std::string("BIN\0", 4) + bin;
  WriteFileAtomic(dir + "/t.glb", glb);
  const EnuFrame area(Geodetic{46.5, 6.6, 400});
  Mesh m;
  m.area = area;
  AppendTileContent(dir + "/t.glb", area.ecef_from_enu().Matrix4(), &m, nullptr);
  ASSERT_EQ(m.faces.size(), 2u);  // the strip's two triangles
  ASSERT_EQ(m.vertices.size(), 4u);
  // glTF (x, y, z) + node translation (1, 2, 3), then y-up -> z-up (x, -z, y), then + RTC.
  auto expect = [&](int i, double x, double y, double z) {
    EXPECT_NEAR(m.vertices[i].x(), x, 1e-4) << i;
    EXPECT_NEAR(m.vertices[i].y(), y, 1e-4) << i;
    EXPECT_NEAR(m.vertices[i].z(), z, 1e-4) << i;
  };
  expect(0, 101, 197, 7);
  expect(3, 111, 177, 7);
  // uv (1, 0) -> offset + scale: (0.75, 0) in glTF, (0.75, 1) in the mesh (v up).
  ASSERT_EQ(m.uvs.size(), 4u);
  EXPECT_NEAR(m.uvs[1].x(), 0.75, 1e-6);
  EXPECT_NEAR(m.uvs[1].y(), 1.0, 1e-6);
  ASSERT_EQ(m.textures.size(), 1u);
  const Eigen::Vector3f c = m.textures[0].Sample(0.5f, 0.5f);
  EXPECT_GT(c.x(), 0.9f);  // red, decoded from WebP
  EXPECT_LT(c.y(), 0.1f);
}

}  // namespace
}  // namespace rim
