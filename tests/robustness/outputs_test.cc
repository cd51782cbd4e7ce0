// Issue 30, item 1: no command destroys its own inputs. Every case is a command line whose output
// is (a symlink or hard link to) one of its inputs, a file of a database, or another of its
// outputs: refused before anything is written, naming both paths and the command, and the input
// left byte-identical. The shared check (data/core/paths.h) is tested on its own too.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include "data/commands.h"
#include "data/core/check.h"
#include "data/core/fs.h"
#include "data/core/paths.h"
#include "infer/export/commands.h"
#include "infer/localize/commands.h"
#include "infer/match/commands.h"
#include "infer/nets/commands.h"
#include "infer/weights/commands.h"
#include "tests/cli_util.h"
#include "tests/test_util.h"
#include "train/commands.h"
#include "train/teacher_commands.h"

namespace rim {
namespace {
namespace fs = std::filesystem;

using test::CommandError;
using test::ErrorOf;

#define EXPECT_HAS(text, words) \
  EXPECT_NE((text).find(words), std::string::npos) << "message: " << (text)

void Write(const std::string& path, const std::string& text) {
  fs::create_directories(fs::path(path).parent_path());
  std::ofstream(path) << text;
}

// A folder that looks like a reference database to the checks: a manifest and an area.
std::string FakeDatabase(const std::string& root) {
  const std::string db = root + "/db";
  Write(db + "/views.csv", "id,image\nv0,images/v0.jpg\n");
  Write(db + "/area.json", "{}\n");
  Write(db + "/images/v0.jpg", "not a jpeg");
  Write(db + "/index-sift/global.safetensors", "an index");
  return db;
}

// ---- the shared check ----

TEST(OutputsNeverTouchInputs, AnOutputEqualToAnInputIsRefusedResolved) {
  const std::string dir = test::MakeTempDir("paths-equal");
  Write(dir + "/a/in.csv", "x");
  const std::string e = ErrorOf([&] {
    CheckOutputsAgainstInputs("rim test", {dir + "/a/in.csv"}, {dir + "/a/../a/in.csv"});
  });
  EXPECT_HAS(e, "rim test: the output '" + dir + "/a/../a/in.csv' (" + dir + "/a/in.csv)");
  EXPECT_HAS(e, "is its input '" + dir + "/a/in.csv'");
  // a new file beside it, or a new file inside a folder input, is fine
  EXPECT_EQ(ErrorOf([&] {
              CheckOutputsAgainstInputs("rim test", {dir + "/a/in.csv", dir + "/a"},
                                        {dir + "/a/out.csv", dir + "/a/index/x"});
            }),
            "");
  fs::remove_all(dir);
}

TEST(OutputsNeverTouchInputs, ASymlinkToAnInputIsRefused) {
  const std::string dir = test::MakeTempDir("paths-symlink");
  Write(dir + "/in.csv", "x");
  fs::create_symlink(dir + "/in.csv", dir + "/link.csv");
  fs::create_directory_symlink(dir, dir + "/dirlink");
  for (const std::string& out : {dir + "/link.csv", dir + "/dirlink/in.csv"}) {
    const std::string e =
        ErrorOf([&] { CheckOutputsAgainstInputs("rim test", {dir + "/in.csv"}, {out}); });
    EXPECT_HAS(e, "rim test: the output '" + out + "' (" + dir + "/in.csv) is its input");
  }
  fs::remove_all(dir);
}

TEST(OutputsNeverTouchInputs, AHardLinkToAnInputIsRefused) {
  const std::string dir = test::MakeTempDir("paths-hardlink");
  Write(dir + "/in.csv", "x");
  fs::create_hard_link(dir + "/in.csv", dir + "/other.csv");
  const std::string e = ErrorOf(
      [&] { CheckOutputsAgainstInputs("rim test", {dir + "/in.csv"}, {dir + "/other.csv"}); });
  EXPECT_HAS(e, "rim test: the output '" + dir + "/other.csv' is its input '" + dir +
                    "/in.csv' (the same file)");
  fs::remove_all(dir);
}

TEST(OutputsNeverTouchInputs, TwoOutputsThatAreOneFileAreRefused) {
  const std::string dir = test::MakeTempDir("paths-outputs");
  const std::string e = ErrorOf([&] {
    CheckOutputsAgainstInputs("rim test", {}, {dir + "/x", dir + "/./x"});
  });
  EXPECT_HAS(e, "rim test: the outputs '" + dir + "/x' and '" + dir + "/./x'");
  EXPECT_HAS(e, "are one file");
  fs::remove_all(dir);
}

TEST(OutputsNeverTouchInputs, AnOutputInsideAFolderReadWholeIsRefused) {
  const std::string dir = test::MakeTempDir("paths-tree");
  const std::string e = ErrorOf([&] {
    CheckOutputsAgainstInputs("rim test", {}, {dir + "/db/images/new.jpg"}, {dir + "/db/images"});
  });
  EXPECT_HAS(e, "lies inside '" + dir + "/db/images', a folder it reads");
  fs::remove_all(dir);
}

TEST(OutputsNeverTouchInputs, AnExistingDatabaseFileIsRefusedANewFileIsNot) {
  const std::string dir = test::MakeTempDir("paths-db");
  const std::string db = FakeDatabase(dir);
  for (const char* f :
       {"views.csv", "area.json", "images/v0.jpg", "index-sift/global.safetensors"}) {
    const std::string e =
        ErrorOf([&] { CheckOutputsAreNotDatabaseFiles("rim test", {db + "/" + f}); });
    EXPECT_HAS(e, "is a file of the database '" + db + "'");
  }
  EXPECT_EQ(ErrorOf([&] {
              CheckOutputsAreNotDatabaseFiles(
                  "rim test", {db + "/index-rim/global.safetensors", db + "/pairs.csv"});
            }),
            "");
  fs::remove_all(dir);
}

// ---- the commands of the issue ----

// `args` is refused naming `words`, and `protect` keeps its bytes.
template <typename Add>
void ExpectRefusedAndKept(Add add, const std::vector<std::string>& args, const std::string& words,
                          const std::string& protect) {
  const std::string before = ReadFileToString(protect);
  const std::string e = CommandError(add, args);
  EXPECT_HAS(e, words);
  EXPECT_EQ(ReadFileToString(protect), before) << protect << " was changed";
}

TEST(OutputsNeverTouchInputs, PairsIntoTheDatabaseManifest) {
  const std::string dir = test::MakeTempDir("cmd-pairs");
  const std::string db = FakeDatabase(dir);
  ExpectRefusedAndKept(AddDataCommands, {"pairs", "--db", db, "--out", db + "/views.csv"},
                       "rim pairs: the output '" + db + "/views.csv' is its input",
                       db + "/views.csv");
  fs::remove_all(dir);
}

// rim localize / calibrate / eval: the poses, the calibration and the report never replace the
// query set or the database they read.
TEST(OutputsNeverTouchInputs, LocalizeCalibrateAndEvalOverTheirQueries) {
  const std::string dir = test::MakeTempDir("cmd-localize");
  const std::string db = FakeDatabase(dir);
  const std::string q = dir + "/q";
  Write(q + "/queries.csv", "id,image\nq0,images/q0.jpg\n");
  ExpectRefusedAndKept(
      AddLocalizeCommands, {"localize", "--db", db, "--queries", q, "--out", q + "/queries.csv"},
      "rim localize: the output '" + q + "/queries.csv' is its input", q + "/queries.csv");
  ExpectRefusedAndKept(
      AddLocalizeCommands, {"localize", "--db", db, "--queries", q, "--out", db + "/views.csv"},
      "rim localize: the output '" + db + "/views.csv' is its input", db + "/views.csv");
  ExpectRefusedAndKept(
      AddLocalizeCommands, {"calibrate", "--db", db, "--queries", q, "--out", q + "/queries.csv"},
      "rim calibrate: the output '" + q + "/queries.csv' is its input", q + "/queries.csv");
  EXPECT_HAS(CommandError(AddLocalizeCommands, {"eval", "--db", db, "--queries", q, "--report",
                                                dir + "/r", "--out", q + "/queries.csv"}),
             "rim eval: the output '" + q + "/queries.csv' is its input");
  EXPECT_HAS(
      CommandError(AddLocalizeCommands, {"eval", "--db", db, "--queries", q, "--report", db}),
      "rim eval: the output '" + db + "' is its input");
  fs::remove_all(dir);
}

TEST(OutputsNeverTouchInputs, ImportQueriesOverItsInput) {
  const std::string dir = test::MakeTempDir("cmd-import");
  Write(dir + "/x.csv", "image,lat,lon,alt,yaw,pitch,roll\n");
  ExpectRefusedAndKept(
      AddDataCommands, {"import-queries", "--dji", dir + "/x.csv", "--out", dir + "/x.csv"},
      "rim import-queries: the output '" + dir + "/x.csv' is its input", dir + "/x.csv");
  // without --out it writes queries.csv beside its input: over an input of that name
  Write(dir + "/queries.csv", "image,lat,lon,alt,yaw,pitch,roll\n");
  ExpectRefusedAndKept(AddDataCommands, {"import-queries", "--dji", dir + "/queries.csv"},
                       "rim import-queries: the output '" + dir + "/queries.csv' is its input",
                       dir + "/queries.csv");
  fs::remove_all(dir);
}

TEST(OutputsNeverTouchInputs, BenchRenderNeverRemovesADatabaseOrItsMesh) {
  const std::string dir = test::MakeTempDir("cmd-bench-render");
  const std::string db = FakeDatabase(dir);
  ExpectRefusedAndKept(
      AddDataCommands, {"bench", "render", "--out", db},
      "rim bench render: the output '" + db + "/views.csv' is a file of the database",
      db + "/views.csv");
  Write(dir + "/m/mesh.obj", "v 0 0 0\n");
  ExpectRefusedAndKept(AddDataCommands,
                       {"bench", "render", "--mesh", dir + "/m/mesh.obj", "--out", dir + "/m"},
                       "holds its input '" + dir + "/m/mesh.obj'", dir + "/m/mesh.obj");
  fs::remove_all(dir);
}

TEST(OutputsNeverTouchInputs, ExportAndPackOverADatabaseFile) {
  const std::string dir = test::MakeTempDir("cmd-export");
  const std::string db = FakeDatabase(dir);
  ExpectRefusedAndKept(
      AddExportCommands, {"export", "--preset", "tiny", "--out", db + "/views.csv"},
      "rim export: the output '" + db + "/views.csv' is a file of the database", db + "/views.csv");
  Write(dir + "/m.safetensors", "weights");
  ExpectRefusedAndKept(
      AddWeightsCommands, {"pack", "--in", dir + "/m.safetensors", "--out", db + "/views.csv"},
      "rim pack: the output '" + db + "/views.csv' is a file of the database", db + "/views.csv");
  ExpectRefusedAndKept(
      AddWeightsCommands,
      {"pack", "--in", dir + "/m.safetensors", "--out", dir + "/./m.safetensors"},
      "rim pack: the output '" + dir + "/./m.safetensors' (" + dir + "/m.safetensors) is its input",
      dir + "/m.safetensors");
  fs::remove_all(dir);
}

TEST(OutputsNeverTouchInputs, ExportOutAndSaveModelAreOneFile) {
  const std::string dir = test::MakeTempDir("cmd-export2");
  const std::string e = CommandError(AddExportCommands, {"export", "--preset", "tiny", "--out",
                                                         dir + "/x", "--save-model", dir + "/x"});
  EXPECT_HAS(e, "rim export: the outputs '" + dir + "/x' and '" + dir + "/x' are one file");
  EXPECT_FALSE(fs::exists(dir + "/x"));
  fs::remove_all(dir);
}

TEST(OutputsNeverTouchInputs, EncodeOverTheIndexOfADatabase) {
  const std::string dir = test::MakeTempDir("cmd-encode");
  const std::string db = FakeDatabase(dir);
  ExpectRefusedAndKept(
      AddNetsCommands,
      {"encode", "--model", "tiny", "--images", db + "/images", "--out",
       db + "/index-sift/global.safetensors"},
      "rim encode: the output '" + db + "/index-sift/global.safetensors' is a file of the database",
      db + "/index-sift/global.safetensors");
  fs::remove_all(dir);
}

TEST(OutputsNeverTouchInputs, MatchOverOneOfItsImages) {
  const std::string dir = test::MakeTempDir("cmd-match");
  Write(dir + "/out/matches.png", "image a");
  Write(dir + "/b.png", "image b");
  ExpectRefusedAndKept(AddMatchCommands,
                       {"match", "--image-a", dir + "/out/matches.png", "--image-b", dir + "/b.png",
                        "--out", dir + "/out"},
                       "rim match: the output '" + dir + "/out/matches.png' is its input",
                       dir + "/out/matches.png");
  fs::remove_all(dir);
}

TEST(OutputsNeverTouchInputs, TrainerOverItsInput) {
  const std::string dir = test::MakeTempDir("cmd-train");
  Write(dir + "/run/teacher_log.jsonl", "{}\n");
  ExpectRefusedAndKept(
      AddTeacherCommands,
      {"train", "teacher", "--pairs", dir + "/run/teacher_log.jsonl", "--out", dir + "/run"},
      "rim train teacher: the output '" + dir + "/run/teacher_log.jsonl' is its input",
      dir + "/run/teacher_log.jsonl");
  EXPECT_FALSE(fs::exists(dir + "/run/run.json"));
  fs::remove_all(dir);
}

}  // namespace
}  // namespace rim
