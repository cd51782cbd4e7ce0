// The synthetic world: deterministic, georeferenced, textured with non-repeating detail, variants
// that keep the layout, and an OBJ round trip.
#include <gtest/gtest.h>

#include <cmath>
#include <set>

#include "data/mesh/load.h"
#include "data/mesh/world.h"
#include "data/core/strings.h"
#include "tests/test_util.h"

namespace rim {
namespace {

WorldOptions Small(const std::string& area) {
  WorldOptions o = WorldPreset(area);
  o.size_m = 160;
  o.texel_m = 0.5;
  return o;
}

TEST(World, DeterministicFromSeed) {
  const Mesh a = MakeSyntheticWorld(Small("urban"));
  const Mesh b = MakeSyntheticWorld(Small("urban"));
  ASSERT_EQ(a.vertices.size(), b.vertices.size());
  ASSERT_EQ(a.faces.size(), b.faces.size());
  for (size_t i = 0; i < a.vertices.size(); ++i) ASSERT_EQ(a.vertices[i], b.vertices[i]);
  ASSERT_EQ(a.textures.size(), b.textures.size());
  for (size_t t = 0; t < a.textures.size(); ++t) ASSERT_EQ(a.textures[t].rgb, b.textures[t].rgb);
  WorldOptions other = Small("urban");
  other.seed = 9;
  EXPECT_NE(MakeSyntheticWorld(other).textures[0].rgb, a.textures[0].rgb);
}

TEST(World, HasTerrainBuildingsAndTrees) {
  const WorldOptions o = Small("urban");
  const Mesh m = MakeSyntheticWorld(o);
  // Terrain grid: first vertex at the south-west corner, vertex 21 * 21 - 1 at the north-east.
  EXPECT_NEAR(m.vertices[0].x(), -80, 1e-4);
  EXPECT_NEAR(m.vertices[0].y(), -80, 1e-4);
  EXPECT_NEAR(m.vertices[21 * 21 - 1].x(), 80, 1e-4);
  EXPECT_NEAR(m.vertices[21 * 21 - 1].y(), 80, 1e-4);
  const Eigen::AlignedBox3f box = m.Bounds();
  EXPECT_GT(box.max().z(), 15.0f);  // buildings stand above the terrain
  int facade_faces = 0, tree_faces = 0;
  for (int f : m.face_material) {
    facade_faces += StartsWith(m.materials[f].name, "facade");
    tree_faces += m.materials[f].name == "foliage";
  }
  EXPECT_GT(facade_faces, 40);
  EXPECT_GT(tree_faces, 12);
  EXPECT_NEAR(m.area.origin().lat_deg, o.origin.lat_deg, 1e-12);
  // Terrain vertices follow the height function.
  EXPECT_NEAR(m.vertices[0].z(), WorldTerrainHeight(o, -80, -80), 1e-4);
}

// Ground texture patches (8 m x 8 m) at 30 places differ from each other: no visible tiling.
TEST(World, GroundTextureDoesNotRepeat) {
  const Mesh m = MakeSyntheticWorld(Small("train"));
  const Texture& t = m.textures[0];
  const int p = 16;
  std::vector<std::vector<int>> patches;
  for (int k = 0; k < 30; ++k) {
    const int r0 = (k * 37) % (t.height - p), c0 = (k * 53 + 11) % (t.width - p);
    std::vector<int> v;
    for (int r = 0; r < p; ++r)
      for (int c = 0; c < p; ++c) v.push_back(t.rgb[((r0 + r) * t.width + c0 + c) * 3 + 1]);
    patches.push_back(v);
  }
  for (size_t i = 0; i < patches.size(); ++i) {
    for (size_t j = i + 1; j < patches.size(); ++j) {
      double diff = 0;
      for (size_t k = 0; k < patches[i].size(); ++k)
        diff += std::abs(patches[i][k] - patches[j][k]);
      EXPECT_GT(diff / patches[i].size(), 2.0) << "patches " << i << " and " << j;
    }
  }
  // Plenty of distinct local detail: many different 8-bit values.
  std::set<int> values(t.rgb.begin(), t.rgb.end());
  EXPECT_GT(values.size(), 150u);
}

TEST(World, VariantKeepsTerrainChangesAppearance) {
  WorldOptions o = Small("urban");
  const Mesh ref = MakeSyntheticWorld(o);
  o.variant = 1;
  o.changed_buildings = 0.5;
  const Mesh q = MakeSyntheticWorld(o);
  const int n_terrain = 21 * 21;  // 160 m / 8 m cells
  for (int i = 0; i < n_terrain; ++i) ASSERT_EQ(ref.vertices[i], q.vertices[i]);
  EXPECT_NE(ref.textures[0].rgb, q.textures[0].rgb);  // season
  EXPECT_FALSE(ref.faces.size() == q.faces.size() &&
               ref.vertices == q.vertices);  // changed buildings
}

TEST(World, ObjRoundTrip) {
  WorldOptions o = Small("park");
  o.size_m = 80;
  const Mesh m = MakeSyntheticWorld(o);
  const std::string dir = test::MakeTempDir("world-obj");
  SaveMeshObj(m, dir + "/world.obj");
  const Mesh back = LoadMesh(dir + "/world.obj");
  EXPECT_EQ(back.faces.size(), m.faces.size());
  // Unused materials are dropped on load; the ground texture comes back bit-exact (PNG).
  bool ground_found = false;
  for (const Texture& t : back.textures)
    ground_found |= t.width == m.textures[0].width && t.rgb == m.textures[0].rgb;
  EXPECT_TRUE(ground_found);
  EXPECT_NEAR(back.area.origin().lon_deg, m.area.origin().lon_deg, 1e-12);
  const Eigen::AlignedBox3f a = m.Bounds(), b = back.Bounds();
  EXPECT_LT((a.min() - b.min()).norm(), 1e-3);
  EXPECT_LT((a.max() - b.max()).norm(), 1e-3);
}

TEST(World, PresetsAreDisjoint) {
  const EnuFrame urban(WorldPreset("urban").origin);
  for (const char* other : {"train", "park"}) {
    const Eigen::Vector3d d = urban.GeodeticToEnu(WorldPreset(other).origin);
    EXPECT_GT(d.head<2>().norm(), 1000.0) << other;
  }
}

}  // namespace
}  // namespace rim
