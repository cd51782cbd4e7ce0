// Issue 17, item 6 ("silent values") on the data side: every case is an input, the words of the
// refusal, and nothing written.
//   - options that were silently replaced by a default (--spacing 0, --focal -5, --extent -100)
//     and integers that overflowed (--shard 0/99999999999, a CSV "width" of 1e12)
//   - empty results ("views kept 0", "0 pairs") are errors unless --allow-empty
//   - duplicate ids / files in views.csv and queries.csv; a BOM; a column named twice
//   - truncated JPEG/PNG files and absurd image sizes refused before decoding, naming the file
//   - a GLB claiming a 4 GB chunk refused before assimp reads it; a missing .mtl warns
#include <gtest/gtest.h>

#include <spdlog/sinks/ostream_sink.h>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <sstream>
#include <string>
#include <vector>

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include "data/commands.h"
#include "data/core/check.h"
#include "data/core/fs.h"
#include "data/core/image_file.h"
#include "data/db/csv.h"
#include "data/db/database.h"
#include "data/db/queries.h"
#include "data/mesh/load.h"
#include "data/render/sampler.h"
#include "tests/cli_util.h"
#include "tests/test_util.h"

namespace rim {
namespace {
namespace fs = std::filesystem;

using test::ErrorOf;

#define EXPECT_HAS(text, words) \
  EXPECT_NE((text).find(words), std::string::npos) << "message: " << (text)

// ---- options and integers ----

TEST(SilentValues, ShardIsParsedWithRangeChecks) {
  EXPECT_EQ(Shard::Parse("3/4").index, 3);
  EXPECT_EQ(Shard::Parse("3/4").count, 4);
  EXPECT_HAS(ErrorOf([] { Shard::Parse("0/99999999999"); }), "count 99999999999 is out of range");
  EXPECT_HAS(ErrorOf([] { Shard::Parse("99999999999999999999/2"); }), "shard must look like i/n");
  EXPECT_HAS(ErrorOf([] { Shard::Parse("0/0"); }), "0 <= i < n");
  EXPECT_HAS(ErrorOf([] { Shard::Parse("-1/4"); }), "shard must look like i/n");
  EXPECT_HAS(ErrorOf([] { Shard::Parse("4/4"); }), "0 <= i < n");
  EXPECT_HAS(ErrorOf([] { Shard::Parse("1/4x"); }), "shard must look like i/n");
  EXPECT_HAS(ErrorOf([] { Shard::Parse("0"); }), "shard must look like i/n");
}

const std::vector<std::string> kRender = {"render",       "--mesh",    "synthetic:train",
                                          "--world-size", "180",       "--world-texel",
                                          "0.5",          "--width",   "64",
                                          "--height",     "48",        "--altitudes",
                                          "560",          "--pitches", "-90",
                                          "--yaws",       "0"};

// kRender with `more` (flag value pairs, or a lone flag) replacing or added to its options.
std::string Render(const std::string& out, const std::vector<std::string>& more) {
  std::vector<std::string> a = kRender;
  a.insert(a.end(), {"--out", out});
  for (size_t i = 0; i < more.size(); ++i) {
    const bool has_value = i + 1 < more.size() && more[i + 1].rfind("--", 0) != 0;
    auto at = std::find(a.begin(), a.end(), more[i]);
    if (has_value && at != a.end()) {
      *(at + 1) = more[i + 1];
    } else {
      a.push_back(more[i]);
      if (has_value) a.push_back(more[i + 1]);
    }
    if (has_value) ++i;
  }
  return test::CommandError(&AddDataCommands, a);
}

TEST(SilentValues, RenderOptionsAreUsedOrRefusedNeverReplaced) {
  const std::string parent = test::MakeTempDir("rob-values");
  const std::string out = parent + "/db";
  struct Case {
    std::vector<std::string> args;
    std::string words;
  };
  for (const Case& c : std::vector<Case>{
           {{"--spacing", "0"}, "--spacing must be a positive distance (m), got 0"},
           {{"--spacing", "-40"}, "--spacing must be a positive distance (m), got -40"},
           {{"--extent", "-100"}, "--extent must be a positive half-size (m), got -100"},
           {{"--focal", "-5"}, "--focal must be a positive number of pixels, got -5"},
           {{"--hfov", "0"}, "--hfov must be between 0 and 180"},
           {{"--width", "0"}, "--width and --height must be positive"},
           {{"--min-valid", "1.5"}, "--min-valid must be a fraction"},
           {{"--shard", "0/99999999999"}, "out of range"}}) {
    EXPECT_HAS(Render(out, c.args), c.words);
    EXPECT_FALSE(fs::exists(out)) << c.words;
  }
  fs::remove_all(parent);
}

TEST(SilentValues, CsvIntegersAreRangeChecked) {
  const std::string dir = test::MakeTempDir("rob-csv");
  std::ofstream(dir + "/q.csv")
      << "id,image,width,height,fx,fy,cx,cy\nq0,images/q0.jpg,1e12,480,500,500,320,240\n";
  EXPECT_HAS(ErrorOf([&] { ReadQueriesCsv(dir + "/q.csv"); }),
             "column 'width' value 1e12 is out of range");
  std::ofstream(dir + "/q.csv")
      << "id,image,width,height,fx,fy,cx,cy\nq0,images/q0.jpg,640.5,480,500,500,320,240\n";
  EXPECT_HAS(ErrorOf([&] { ReadQueriesCsv(dir + "/q.csv"); }), "column 'width' is not an integer");
  fs::remove_all(dir);
}

// ---- empty results ----

TEST(EmptyResults, RenderKeepingNoViewIsAnErrorUnlessAllowed) {
  const std::string parent = test::MakeTempDir("rob-empty");
  // Horizontal views from 560 m see mostly sky: every view is dropped.
  std::string e = Render(parent + "/db", {"--spacing", "40", "--extent", "40", "--pitches", "0"});
  EXPECT_HAS(e, "no view was kept in '" + parent + "/db'");
  EXPECT_HAS(e, "9 requested, 9 dropped");
  EXPECT_HAS(e, "--allow-empty");
  EXPECT_FALSE(fs::exists(parent + "/db/views.csv"));
  EXPECT_EQ(Render(parent + "/db",
                   {"--spacing", "40", "--extent", "40", "--pitches", "0", "--allow-empty"}),
            "");
  EXPECT_TRUE(fs::exists(parent + "/db/views.csv"));
  fs::remove_all(parent);
}

TEST(EmptyResults, NoPairIsAnErrorUnlessAllowed) {
  const std::string parent = test::MakeTempDir("rob-nopairs");
  ASSERT_EQ(Render(parent + "/db", {"--spacing", "40", "--extent", "40"}), "");
  const std::vector<std::string> pairs = {
      "pairs",          "--db", parent + "/db",   "--out", parent + "/pairs.csv",
      "--min-distance", "5000", "--max-distance", "6000"};  // farther than any two views
  std::string e = test::CommandError(&AddDataCommands, pairs);
  EXPECT_HAS(e, "no pair satisfies the bounds");
  EXPECT_HAS(e, "nothing written to '" + parent + "/pairs.csv'");
  EXPECT_FALSE(fs::exists(parent + "/pairs.csv"));
  std::vector<std::string> allowed = pairs;
  allowed.push_back("--allow-empty");
  EXPECT_EQ(test::CommandError(&AddDataCommands, allowed), "");
  EXPECT_TRUE(fs::exists(parent + "/pairs.csv"));
  fs::remove_all(parent);
}

// ---- duplicates and CSV headers ----

const std::string kQueryHeader = "id,image,width,height,fx,fy,cx,cy\n";

TEST(Duplicates, QueryIdsAreUnique) {
  const std::string dir = test::MakeTempDir("rob-dupq");
  std::ofstream(dir + "/queries.csv") << kQueryHeader << "q0,images/a.jpg,640,480,500,500,320,240\n"
                                      << "q1,images/b.jpg,640,480,500,500,320,240\n"
                                      << "q0,images/c.jpg,640,480,500,500,320,240\n";
  const std::string e = ErrorOf([&] { ReadQueriesCsv(dir + "/queries.csv"); });
  EXPECT_HAS(e, "queries.csv' row 4: query id q0 already appears in row 2");
  fs::remove_all(dir);
}

TEST(Duplicates, ViewIdsAndFilesAreUnique) {
  const std::string dir = test::MakeTempDir("rob-dupv");
  const EnuFrame area(Geodetic{46.5, 6.6, 400});
  std::vector<ViewRow> rows(2);
  for (int k = 0; k < 2; ++k) {
    ViewRow& r = rows[k];
    r.index = k;
    r.id = "v" + std::to_string(k);
    r.image = "images/" + r.id + ".png";
    r.coords = "coords/" + r.id + ".rcm";
    r.position = area.EnuToGeodetic({20.0 * k, 0, 150});
    r.attitude = {0, -90, 0};
    r.ecef_from_cam = EcefFromCamPose(r.position, r.attitude);
    r.camera = PinholeCamera::FromFocal(8, 6, 10.0);
  }
  WriteViewsCsv(dir + "/views.csv", rows);
  EXPECT_EQ(ReadViewsCsv(dir + "/views.csv").size(), 2u);
  std::vector<ViewRow> same_id = rows;
  same_id[1].id = "v0";
  same_id[1].image = "images/other.png";
  same_id[1].coords = "coords/other.rcm";
  WriteViewsCsv(dir + "/views.csv", same_id);
  EXPECT_HAS(ErrorOf([&] { ReadViewsCsv(dir + "/views.csv"); }),
             "views.csv' row 3: view id v0 already appears in row 2");
  std::vector<ViewRow> same_file = rows;
  same_file[1].coords = rows[0].coords;
  WriteViewsCsv(dir + "/views.csv", same_file);
  EXPECT_HAS(ErrorOf([&] { ReadViewsCsv(dir + "/views.csv"); }),
             "row 3 (id v1): 'coords/v0.rcm' is already the file of row 2");
  fs::remove_all(dir);
}

TEST(CsvHeader, ByteOrderMarkIsIgnoredAndRepeatedColumnsRefused) {
  const std::string dir = test::MakeTempDir("rob-bom");
  std::ofstream(dir + "/queries.csv")
      << "\xEF\xBB\xBF" << kQueryHeader << "q0,images/a.jpg,640,480,500,500,320,240\n";
  EXPECT_EQ(ReadQueriesCsv(dir + "/queries.csv").at(0).id, "q0");  // was: "no column 'id'"
  std::ofstream(dir + "/queries.csv")
      << "id,image,id,width,height,fx,fy,cx,cy\nq0,a.jpg,q1,640,480,500,500,320,240\n";
  EXPECT_HAS(ErrorOf([&] { ReadQueriesCsv(dir + "/queries.csv"); }),
             "column 'id' appears twice in the header");
  fs::remove_all(dir);
}

// ---- image files ----

std::string Jpeg(int w, int h) {
  cv::Mat m(h, w, CV_8UC3);
  cv::randu(m, 0, 255);
  std::vector<uchar> buf;
  cv::imencode(".jpg", m, buf);
  return std::string(buf.begin(), buf.end());
}

std::string Png(int w, int h) {
  cv::Mat m(h, w, CV_8UC3, cv::Scalar(10, 20, 30));
  std::vector<uchar> buf;
  cv::imencode(".png", m, buf);
  return std::string(buf.begin(), buf.end());
}

TEST(ImageFiles, CompleteFilesPassWithTheirSize) {
  const ImageFileInfo j = ProbeImageBytes(Jpeg(64, 48), "a.jpg");
  EXPECT_EQ(j.format, "jpeg");
  EXPECT_EQ(j.width, 64);
  EXPECT_EQ(j.height, 48);
  const ImageFileInfo p = ProbeImageBytes(Png(30, 20), "a.png");
  EXPECT_EQ(p.format, "png");
  EXPECT_EQ(p.width, 30);
  EXPECT_EQ(p.height, 20);
  EXPECT_EQ(ProbeImageBytes("BM not probed", "a.bmp").format, "");
  // Bytes after the end-of-image marker (camera trailers) are not a truncation.
  EXPECT_EQ(ProbeImageBytes(Jpeg(64, 48) + std::string(100, '\0'), "t.jpg").width, 64);
}

TEST(ImageFiles, TruncatedFilesAreRefusedNamingThem) {
  const std::string dir = test::MakeTempDir("rob-trunc");
  const std::string jpg = Jpeg(64, 48);
  for (size_t keep : {jpg.size() - 2, jpg.size() / 2, size_t(200), size_t(20), size_t(3)}) {
    WriteFileAtomic(dir + "/cut.jpg", jpg.substr(0, keep));
    const std::string e = ErrorOf([&] { ProbeImageFile(dir + "/cut.jpg"); });
    EXPECT_HAS(e, "image '" + dir + "/cut.jpg' is truncated or corrupt");
  }
  const std::string png = Png(30, 20);
  WriteFileAtomic(dir + "/cut.png", png.substr(0, png.size() - 12));  // without IEND
  EXPECT_HAS(ErrorOf([&] { ProbeImageFile(dir + "/cut.png"); }),
             "cut.png' is truncated or corrupt: the PNG data ends");
  fs::remove_all(dir);
}

TEST(ImageFiles, AbsurdSizesAreRefusedBeforeDecoding) {
  // A 64 x 48 JPEG whose frame header claims 20000 x 20000 (4.8 GB decoded).
  std::string j = Jpeg(64, 48);
  size_t sof = 0;
  for (size_t i = 2; i + 1 < j.size(); ++i) {
    if (uint8_t(j[i]) == 0xFF && (uint8_t(j[i + 1]) == 0xC0 || uint8_t(j[i + 1]) == 0xC2)) {
      sof = i;
      break;
    }
  }
  ASSERT_GT(sof, 0u);
  for (size_t at : {sof + 5, sof + 7}) {
    j[at] = char(20000 >> 8);
    j[at + 1] = char(20000 & 0xFF);
  }
  EXPECT_HAS(ErrorOf([&] { ProbeImageBytes(j, "huge.jpg"); }),
             "image 'huge.jpg' is 20000x20000: larger than");
  std::string p = Png(30, 20);
  for (size_t at : {size_t(16), size_t(20)}) {  // IHDR width, height
    p[at] = 0;
    p[at + 1] = 0;
    p[at + 2] = char(30000 >> 8);
    p[at + 3] = char(30000 & 0xFF);
  }
  EXPECT_HAS(ErrorOf([&] { ProbeImageBytes(p, "huge.png"); }), "is 30000x30000: larger than");
  p[16] = p[17] = p[18] = p[19] = 0;
  EXPECT_HAS(ErrorOf([&] { ProbeImageBytes(p, "zero.png"); }), "declares a size of 0x30000");
}

// ---- meshes ----

std::string Georef(const std::string& mesh) {
  const std::string side =
      (fs::path(mesh).parent_path() / (fs::path(mesh).stem().string() + ".georef.json")).string();
  WriteFileAtomic(side, R"({"origin": {"lat": 46.5, "lon": 6.6, "h": 400}})");
  return side;
}

TEST(Meshes, GlbClaimingHugeChunksIsRefusedBeforeReading) {
  const std::string dir = test::MakeTempDir("rob-glb");
  // The issue's 47-byte GLB: a header of 47 bytes, then a JSON chunk claiming 4 GB.
  std::string glb(47, '\0');
  auto put = [&](size_t at, uint32_t v) { std::memcpy(&glb[at], &v, 4); };
  std::memcpy(&glb[0], "glTF", 4);
  put(4, 2);
  put(8, 47);
  put(12, 0xF0000000u);
  std::memcpy(&glb[16], "JSON", 4);
  WriteFileAtomic(dir + "/bad.glb", glb);
  Georef(dir + "/bad.glb");
  std::string e = ErrorOf([&] { LoadMesh(dir + "/bad.glb", {}); });
  EXPECT_HAS(e, "bad.glb': GLB chunk at byte 12 claims 4026531840 bytes but only 27 remain");
  put(8, 0xFFFFFFF0u);  // the header's total length too
  WriteFileAtomic(dir + "/bad.glb", glb);
  EXPECT_HAS(ErrorOf([&] { LoadMesh(dir + "/bad.glb", {}); }),
             "claims 4294967280 bytes but the file has 47");
  fs::remove_all(dir);
}

TEST(Meshes, MissingMaterialLibraryWarns) {
  const std::string dir = test::MakeTempDir("rob-mtl");
  WriteFileAtomic(dir + "/m.obj",
                  "mtllib missing.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl a\nf 1 2 3\n");
  Georef(dir + "/m.obj");
  std::ostringstream log;
  auto sink = std::make_shared<spdlog::sinks::ostream_sink_mt>(log);
  spdlog::default_logger()->sinks().push_back(sink);
  try {
    LoadMesh(dir + "/m.obj", {});
  } catch (const Error&) {
    // whether assimp then reads the mesh does not matter here: the warning came first
  }
  spdlog::default_logger()->sinks().pop_back();
  EXPECT_HAS(log.str(), "material library '" + dir + "/missing.mtl' not found");
  fs::remove_all(dir);
}

}  // namespace
}  // namespace rim
