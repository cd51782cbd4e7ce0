// `rim scene --tileset-out` and `rim render --mesh tileset.json` end to end, in-process: the
// database rendered from the tiles in blocks is the one rendered at once (manifest identical,
// maps but for rays along shared edges), the
// tileset's grid is the mesh's, and the tileset-only options are refused elsewhere.
#include <gtest/gtest.h>

#include <algorithm>
#include <filesystem>
#include <string>

#include "data/commands.h"
#include "data/core/fs.h"
#include "data/core/lock.h"
#include "data/db/coord_map.h"
#include "tests/cli_util.h"
#include "tests/test_util.h"

namespace rim {
namespace {
namespace fs = std::filesystem;

std::string RunRim(const std::vector<std::string>& args) {
  return test::CommandError(AddDataCommands, args);
}

const std::vector<std::string> kWorld = {"--world-size", "120", "--world-texel", "0.5"};
std::vector<std::string> Grid(const std::string& mesh, const std::string& out) {
  return {"render", "--mesh",    mesh,      "--width",   "48",   "--height",
          "36",     "--out",     out,       "--spacing", "20",   "--altitudes",
          "520",    "--pitches", "-90,-60", "--yaws",    "0,120"};
}
std::vector<std::string> Plus(std::vector<std::string> a, const std::vector<std::string>& b) {
  a.insert(a.end(), b.begin(), b.end());
  return a;
}

TEST(RenderTiles, BlocksGiveTheSameDatabaseAsOneScene) {
  const std::string dir = test::MakeTempDir("render_tiles");
  ASSERT_EQ(RunRim(Plus({"scene", "--area", "urban", "--tileset-out", dir + "/tiles", "--out",
                         dir + "/mesh"},
                        kWorld)),
            "");
  const std::string ts = dir + "/tiles/tileset.json";
  ASSERT_EQ(RunRim(Grid(ts, dir + "/whole")), "");
  ASSERT_EQ(RunRim(Plus(Grid(ts, dir + "/blocks"), {"--block", "30", "--tile-cache-mb", "1"})), "");
  ASSERT_EQ(RunRim(Grid(dir + "/mesh/mesh.obj", dir + "/from_mesh")), "");
  const std::string whole = ReadFileToString(dir + "/whole/views.csv");
  EXPECT_EQ(whole, ReadFileToString(dir + "/blocks/views.csv"));
  // The mesh's grid is the tileset's (the same default extent and origin): same rows' poses.
  const std::string mesh_rows = ReadFileToString(dir + "/from_mesh/views.csv");
  EXPECT_EQ(std::count(whole.begin(), whole.end(), '\n'),
            std::count(mesh_rows.begin(), mesh_rows.end(), '\n'));
  // Each block's scene holds every triangle its views see, so the maps agree; a ray that runs
  // exactly along an edge shared by two triangles may take the other one in another BVH (seen:
  // 1 pixel of 38,000 in two of 400 views on a 1.44 km2 world), hence a bound, not equality.
  int maps = 0;
  int64_t pixels = 0, differ = 0;
  for (const auto& e : fs::directory_iterator(dir + "/whole/coords")) {
    const std::string name = e.path().filename().string();
    if (e.path().extension() != ".rcm") {  // a dropped view's marker: dropped in both
      EXPECT_TRUE(fs::exists(dir + "/blocks/coords/" + name)) << name;
      continue;
    }
    const CoordinateMap a = CoordinateMap::Read(e.path().string());
    const CoordinateMap b = CoordinateMap::Read(dir + "/blocks/coords/" + name);
    ASSERT_EQ(a.num_valid(), b.num_valid()) << name;
    for (int r = 0; r < a.height(); ++r)
      for (int c = 0; c < a.width(); ++c) {
        const auto pa = a.PointAtPixel(c, r), pb = b.PointAtPixel(c, r);
        ASSERT_EQ(pa.has_value(), pb.has_value()) << name;
        ++pixels;
        if (pa && (*pa - *pb).norm() > 1e-3) ++differ;
      }
    ++maps;
  }
  EXPECT_GE(maps, 20);
  EXPECT_LE(differ, pixels / 10000) << differ << " of " << pixels << " pixels differ";
}

TEST(RenderTiles, SceneHoldsTheOutputLock) {
  const std::string dir = test::MakeTempDir("scene_lock");
  {
    const OutputLock other = OutputLock::Folder(dir + "/tiles", "rim render");
    test::ExpectCommandRefused(
        AddDataCommands,
        Plus({"scene", "--area", "urban", "--tileset-out", dir + "/tiles"}, kWorld), "rim render");
    test::ExpectCommandRefused(AddDataCommands,
                               Plus({"scene", "--area", "urban", "--out", dir + "/tiles"}, kWorld),
                               "rim render");
    EXPECT_FALSE(fs::exists(dir + "/tiles/tileset.json"));
  }
  EXPECT_EQ(RunRim(Plus({"scene", "--area", "urban", "--tileset-out", dir + "/tiles"}, kWorld)),
            "");
  EXPECT_TRUE(fs::exists(dir + "/tiles/tileset.json"));
}

TEST(RenderTiles, TilesetOptionsAreRefusedElsewhere) {
  const std::string dir = test::MakeTempDir("render_tiles_refuse");
  test::ExpectCommandRefused(AddDataCommands,
                             Plus(Grid("synthetic:urban", dir + "/a"), {"--block", "50"}),
                             "--block and --tile-cache-mb apply to a 3D Tiles tileset.json");
  test::ExpectCommandRefused(AddDataCommands,
                             Plus(Grid("synthetic:urban", dir + "/b"), {"--origin", "46,6,400"}),
                             "--origin applies to a 3D Tiles tileset.json");
  test::ExpectCommandRefused(AddDataCommands, {"scene", "--area", "urban"},
                             "needs --out (a mesh) and/or --tileset-out");
  test::ExpectCommandRefused(AddDataCommands, {"scene", "--out", dir + "/m", "--tile-grid", "3"},
                             "--tile-grid applies to --tileset-out");
  ASSERT_EQ(RunRim(Plus({"scene", "--area", "urban", "--tileset-out", dir + "/tiles"}, kWorld)),
            "");
  const std::string ts = dir + "/tiles/tileset.json";
  test::ExpectCommandRefused(AddDataCommands, Plus(Grid(ts, dir + "/c"), {"--origin", "46,abc,1"}),
                             "is not a number");
  test::ExpectCommandRefused(AddDataCommands, Plus(Grid(ts, dir + "/d"), {"--origin", "95,6,400"}),
                             "not a place on the Earth");
  test::ExpectCommandRefused(AddDataCommands, Plus(Grid(ts, dir + "/e"), {"--max-sse", "0"}),
                             "--max-sse must be a positive");
  test::ExpectCommandRefused(AddDataCommands, Plus(Grid(ts, dir + "/f"), {"--georef", "x.json"}),
                             "--georef applies to a mesh file, not to the tileset");
  // An origin far from the tiles: nothing meets the grid.
  test::ExpectCommandRefused(AddDataCommands,
                             Plus(Grid(ts, dir + "/g"), {"--origin", "10,10,0", "--extent", "50"}),
                             "no tile meets");
}

}  // namespace
}  // namespace rim
