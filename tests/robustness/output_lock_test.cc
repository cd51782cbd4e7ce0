// Issue 17, item 2: one writer per output folder, and a resume only of the run that was asked for.
//   - OutputLock: a second writer (this process or another) is refused with "<folder> is in use
//     by PID N (<command>)"; the lock goes when its owner dies; files in one folder lock apart
//   - render, render-merge, queries and pairs refuse a locked output and write nothing there
//   - PrepareRun (run.json): the same request resumes, another one is refused naming every
//     difference, --overwrite starts over
#include <gtest/gtest.h>

#include <sys/wait.h>
#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <functional>
#include <string>
#include <vector>

#include "data/commands.h"
#include "data/core/check.h"
#include "data/core/fs.h"
#include "data/core/lock.h"
#include "data/core/run_manifest.h"
#include "data/dbbuild/build.h"
#include "data/db/database.h"
#include "data/mesh/world.h"
#include "tests/cli_util.h"
#include "tests/test_util.h"

namespace rim {
namespace {
namespace fs = std::filesystem;
using namespace std::string_literals;

using test::ErrorOf;

#define EXPECT_HAS(text, words) \
  EXPECT_NE((text).find(words), std::string::npos) << "message: " << (text)

std::string Pid(pid_t p) { return "PID " + std::to_string(p); }

// Every entry under `dir` (relative paths), to check that nothing was written.
std::vector<std::string> Listing(const std::string& dir) {
  std::vector<std::string> out;
  for (const auto& e : fs::recursive_directory_iterator(dir))
    out.push_back(fs::relative(e.path(), dir).string());
  std::sort(out.begin(), out.end());
  return out;
}

// ---- the lock itself ----

TEST(OutputLock, SecondWriterIsRefusedWithTheOwnersPid) {
  const std::string dir = test::MakeTempDir("lock") + "/out";
  OutputLock first = OutputLock::Folder(dir, "rim render");  // creates the folder
  ASSERT_TRUE(first.held());
  EXPECT_TRUE(fs::is_directory(dir));
  const std::string e = ErrorOf([&] { OutputLock::Folder(dir, "rim train stage1"); });
  EXPECT_HAS(e, "'" + dir + "' is in use by " + Pid(::getpid()) + " (rim render)");
  first.Release();
  EXPECT_TRUE(OutputLock::Folder(dir, "rim train stage1").held());  // free again
  fs::remove_all(fs::path(dir).parent_path());
}

TEST(OutputLock, AnotherProcessesLockIsRefusedAndGoesWhenItDies) {
  const std::string dir = test::MakeTempDir("lock-child");
  int ready[2], quit[2];
  ASSERT_EQ(::pipe(ready), 0);
  ASSERT_EQ(::pipe(quit), 0);
  const pid_t child = ::fork();
  if (child == 0) {
    ::close(ready[0]);
    ::close(quit[1]);  // else its own copy keeps the pipe open: read() would never see the end
    try {
      OutputLock held = OutputLock::Folder(dir, "rim index");
      char c = 1;
      if (::write(ready[1], &c, 1) != 1) ::_exit(2);
      if (::read(quit[0], &c, 1) < 0) ::_exit(3);  // until the parent closes the pipe
      ::_exit(0);  // a kill -9 would do the same: the kernel drops the lock
    } catch (...) {
      ::_exit(1);
    }
  }
  ::close(ready[1]);
  ::close(quit[0]);
  char c = 0;
  ASSERT_EQ(::read(ready[0], &c, 1), 1);
  const std::string e = ErrorOf([&] { OutputLock::Folder(dir, "rim index"); });
  EXPECT_HAS(e, "is in use by " + Pid(child) + " (rim index)");
  ::close(quit[1]);
  int status = 0;
  ::waitpid(child, &status, 0);
  EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0);
  EXPECT_TRUE(OutputLock::Folder(dir, "rim index").held());
  fs::remove_all(dir);
}

TEST(OutputLock, FilesInOneFolderLockApart) {
  const std::string dir = test::MakeTempDir("lock-files");
  const OutputLock a = OutputLock::File(dir + "/a/pairs.csv", "rim pairs");
  const OutputLock b = OutputLock::File(dir + "/a/other.csv", "rim pairs");
  EXPECT_TRUE(a.held() && b.held());
  EXPECT_HAS(ErrorOf([&] { OutputLock::File(dir + "/a/pairs.csv", "rim mine"); }),
             "'" + dir + "/a/pairs.csv' is in use by " + Pid(::getpid()) + " (rim pairs)");
  EXPECT_HAS(ErrorOf([&] { OutputLock::File(dir + "/a/", "rim mine"); }), "names a folder");
  fs::remove_all(dir);
}

// ---- commands that write into a locked folder ----

const Mesh& TinyWorld() {
  static const Mesh m = [] {
    WorldOptions o = WorldPreset("train");
    o.size_m = 180;
    o.texel_m = 0.5;
    return MakeSyntheticWorld(o);
  }();
  return m;
}

std::vector<ViewSpec> TinyViews() {
  GridOptions g;
  g.x_min = g.y_min = -40;
  g.x_max = g.y_max = 40;
  g.spacing_m = 40;
  g.altitudes_m = {560};
  g.pitches_deg = {-90};
  g.yaws_deg = {0};
  return GridViews(TinyWorld().area, g);
}

BuildOptions TinyOptions() {
  BuildOptions o;
  o.camera = PinholeCamera::FromHorizontalFov(64, 48, 60.0);
  o.progress = false;
  return o;
}

const std::vector<std::string> kRender = {"render",
                                          "--mesh",
                                          "synthetic:train",
                                          "--world-size",
                                          "180",
                                          "--world-texel",
                                          "0.5",
                                          "--width",
                                          "64",
                                          "--height",
                                          "48",
                                          "--spacing",
                                          "40",
                                          "--altitudes",
                                          "560",
                                          "--pitches",
                                          "-90",
                                          "--yaws",
                                          "0"};

std::string CommandError(std::vector<std::string> args, const std::vector<std::string>& more) {
  args.insert(args.end(), more.begin(), more.end());
  return test::CommandError(&AddDataCommands, args);
}

TEST(LockedOutputs, RenderIntoAFolderInUseIsRefusedAndWritesNothing) {
  const Renderer renderer(TinyWorld(), 1);
  const std::string dir = test::MakeTempDir("lock-render");
  const OutputLock other = OutputLock::Folder(dir, "rim render");
  const auto before = Listing(dir);
  std::string e = ErrorOf([&] { BuildDatabase(renderer, TinyViews(), dir, TinyOptions()); });
  EXPECT_HAS(e, "'" + dir + "' is in use by " + Pid(::getpid()) + " (rim render)");
  e = CommandError(kRender, {"--out", dir});
  EXPECT_HAS(e, "is in use by " + Pid(::getpid()));
  EXPECT_EQ(Listing(dir), before);  // no images/, coords/, area.json or views.csv
  // rim positives shares the database writer: refused the same way.
  BuildOptions positives = TinyOptions();
  positives.label = "positives";
  EXPECT_HAS(ErrorOf([&] { BuildDatabase(renderer, TinyViews(), dir, positives); }),
             "is in use by");
  fs::remove_all(dir);
}

TEST(LockedOutputs, MergeWaitsForTheShardsWriterAndQueriesForTheirs) {
  const Renderer renderer(TinyWorld(), 1);
  const std::string dir = test::MakeTempDir("lock-merge");
  BuildOptions shard = TinyOptions();
  shard.manifest = "views.shard-0-of-1.csv";
  BuildDatabase(renderer, TinyViews(), dir, shard);
  {
    const OutputLock rendering = OutputLock::Folder(dir, "rim render");
    EXPECT_HAS(ErrorOf([&] { MergeShards({dir}, dir); }),
               "is in use by " + Pid(::getpid()) + " (rim render)");
    EXPECT_FALSE(fs::exists(dir + "/views.csv"));
  }
  EXPECT_EQ(MergeShards({dir}, dir), 9);

  const std::string flight = test::MakeTempDir("lock-flight");
  const OutputLock flying = OutputLock::Folder(flight, "rim queries");
  EXPECT_HAS(
      test::CommandError(&AddDataCommands, {"queries", "--mesh", "synthetic:train", "--world-size",
                                            "180", "--world-texel", "0.5", "--width", "64",
                                            "--height", "48", "--num", "2", "--out", flight}),
      "'" + flight + "' is in use by " + Pid(::getpid()) + " (rim queries)");
  EXPECT_FALSE(fs::exists(flight + "/queries.csv"));
  EXPECT_FALSE(fs::exists(flight + "/images"));
  fs::remove_all(dir);
  fs::remove_all(flight);
}

TEST(LockedOutputs, PairsIntoAFileInUseIsRefused) {
  const Renderer renderer(TinyWorld(), 1);
  const std::string db = test::MakeTempDir("lock-pairs-db");
  BuildDatabase(renderer, TinyViews(), db, TinyOptions());
  const std::string out = test::MakeTempDir("lock-pairs") + "/pairs.csv";
  const OutputLock other = OutputLock::File(out, "rim pairs");
  const std::string e = test::CommandError(&AddDataCommands, {"pairs", "--db", db, "--out", out});
  EXPECT_HAS(e, "'" + out + "' is in use by " + Pid(::getpid()) + " (rim pairs)");
  EXPECT_FALSE(fs::exists(out));
  fs::remove_all(db);
  fs::remove_all(fs::path(out).parent_path());
}

// ---- run manifests ----

struct FakeRun {
  std::string dir, db;
  nlohmann::json options = {{"lr", 1e-4}, {"seed", 0}, {"size", 112}};
  nlohmann::json Inputs() const {
    return {{"--db", nlohmann::json::array({InputFingerprint(db)})}};
  }
  RunStart Start(bool overwrite = false) const {
    return PrepareRun(dir, {"rim train pretrain", options, Inputs()}, overwrite,
                      {"last.safetensors", "pretrain_log.jsonl"});
  }
};

FakeRun MakeRun() {
  FakeRun r;
  r.dir = test::MakeTempDir("manifest");
  r.db = test::MakeTempDir("manifest-db");
  WriteFileAtomic(r.db + "/views.csv", "index,id\n0,v0\n1,v1\n");
  WriteFileAtomic(r.db + "/area.json", "{}\n");
  return r;
}

TEST(RunManifest, SameRequestResumesAnotherIsRefusedNamingWhatDiffers) {
  FakeRun r = MakeRun();
  ASSERT_EQ(r.Start(), RunStart::kFresh);
  ASSERT_TRUE(fs::exists(r.dir + "/run.json"));
  WriteFileAtomic(r.dir + "/last.safetensors", "checkpoint");
  EXPECT_EQ(r.Start(), RunStart::kResume);
  const std::string manifest = ReadFileToString(r.dir + "/run.json");

  FakeRun lr = r;
  lr.options["lr"] = 1e-3;
  std::string e = ErrorOf([&] { lr.Start(); });
  EXPECT_HAS(e, "cannot resume '" + r.dir + "'");
  EXPECT_HAS(e, "option lr: 0.0001 before, 0.001 now");
  EXPECT_HAS(e, "--overwrite");
  FakeRun two = r;
  two.options["seed"] = 7;
  two.options["size"] = 224;
  e = ErrorOf([&] { two.Start(); });
  EXPECT_HAS(e, "option seed: 0 before, 7 now");
  EXPECT_HAS(e, "option size: 112 before, 224 now");
  FakeRun added = r;
  added.options["lambda_d"] = 0.5;
  EXPECT_HAS(ErrorOf([&] { added.Start(); }), "option lambda_d: (not set) before, 0.5 now");

  // Another database: other contents are refused, the same contents under another path resume.
  FakeRun other_db = r;
  other_db.db = test::MakeTempDir("manifest-db2");
  WriteFileAtomic(other_db.db + "/views.csv", "index,id\n0,v1\n1,v0\n");  // the rows reversed
  WriteFileAtomic(other_db.db + "/area.json", "{}\n");
  e = ErrorOf([&] { other_db.Start(); });
  EXPECT_HAS(e, "input --db[0] views.csv: '" + other_db.db + "' differs from '" + r.db + "'");
  WriteFileAtomic(other_db.db + "/views.csv", "index,id\n0,v0\n1,v1\n");
  EXPECT_EQ(other_db.Start(), RunStart::kResume);
  // The same path with changed contents.
  WriteFileAtomic(r.db + "/area.json", "{\"moved\": 1}\n");
  EXPECT_HAS(ErrorOf([&] { r.Start(); }),
             "input --db[0] area.json: '" + r.db + "' changed since the run started");

  // Nothing was written by the refusals.
  EXPECT_EQ(ReadFileToString(r.dir + "/run.json"), manifest);
  EXPECT_EQ(ReadFileToString(r.dir + "/last.safetensors"), "checkpoint");

  // --overwrite: the earlier run's outputs go, the new request is recorded.
  EXPECT_EQ(lr.Start(/*overwrite=*/true), RunStart::kOverwritten);
  EXPECT_FALSE(fs::exists(r.dir + "/last.safetensors"));
  EXPECT_EQ(nlohmann::json::parse(ReadFileToString(r.dir + "/run.json"))["options"]["lr"], 1e-3);
  EXPECT_EQ(nlohmann::json::parse(ReadFileToString(r.dir + "/run.json"))["command"],
            "rim train pretrain");
  for (const std::string& d : {r.dir, r.db, other_db.db}) fs::remove_all(d);
}

// Issue 30, item 11: a checkpoint whose run.json was deleted, or whose run.json was edited to let
// another request pass, is not resumed (the request that made it is unknown); logs alone are no
// run and start fresh; --overwrite starts over.
TEST(RunManifest, ACheckpointWithoutItsManifestOrWithAnEditedOneNeedsOverwrite) {
  FakeRun r = MakeRun();
  WriteFileAtomic(r.dir + "/last.safetensors", "checkpoint of another request");
  std::string e = ErrorOf([&] { r.Start(); });
  EXPECT_HAS(e, "cannot resume '" + r.dir + "'");
  EXPECT_HAS(e, "(last.safetensors) but no run.json");
  EXPECT_HAS(e, "--overwrite");
  EXPECT_FALSE(fs::exists(r.dir + "/run.json"));  // the refusal wrote nothing
  EXPECT_EQ(ReadFileToString(r.dir + "/last.safetensors"), "checkpoint of another request");
  EXPECT_EQ(r.Start(/*overwrite=*/true), RunStart::kOverwritten);
  EXPECT_FALSE(fs::exists(r.dir + "/last.safetensors"));
  WriteFileAtomic(r.dir + "/last.safetensors", "checkpoint");
  EXPECT_EQ(r.Start(), RunStart::kResume);

  // run.json edited so that another --lr would pass as the recorded request.
  const std::string manifest = ReadFileToString(r.dir + "/run.json");
  nlohmann::json edited = nlohmann::json::parse(manifest);
  ASSERT_TRUE(edited.contains("request_hash"));
  edited["options"]["lr"] = 1e-3;
  WriteFileAtomic(r.dir + "/run.json", edited.dump(2));
  FakeRun lr = r;
  lr.options["lr"] = 1e-3;
  e = ErrorOf([&] { lr.Start(); });
  EXPECT_HAS(e, "run.json was edited after the run started");
  EXPECT_HAS(ErrorOf([&] { r.Start(); }), "run.json was edited after the run started");
  // Whitespace and key order are not edits of the request.
  WriteFileAtomic(r.dir + "/run.json", nlohmann::json::parse(manifest).dump());
  EXPECT_EQ(r.Start(), RunStart::kResume);
  // A manifest written before the hash was recorded is compared as before.
  nlohmann::json old = nlohmann::json::parse(manifest);
  old.erase("request_hash");
  WriteFileAtomic(r.dir + "/run.json", old.dump(2));
  EXPECT_EQ(r.Start(), RunStart::kResume);
  EXPECT_HAS(ErrorOf([&] { lr.Start(); }), "option lr: 0.0001 before, 0.001 now");

  // Only a log of a run killed before its first checkpoint, without run.json: a fresh start.
  fs::remove(r.dir + "/run.json");
  fs::remove(r.dir + "/last.safetensors");
  WriteFileAtomic(r.dir + "/pretrain_log.jsonl", "{\"step\": 0}\n");
  EXPECT_EQ(r.Start(), RunStart::kFresh);
  EXPECT_FALSE(fs::exists(r.dir + "/pretrain_log.jsonl"));

  WriteFileAtomic(r.dir + "/run.json", "{not json");
  WriteFileAtomic(r.dir + "/last.safetensors", "checkpoint");
  EXPECT_HAS(ErrorOf([&] { r.Start(); }), "run.json' is malformed");
  EXPECT_EQ(r.Start(true), RunStart::kOverwritten);
  EXPECT_FALSE(fs::exists(r.dir + "/last.safetensors"));
  EXPECT_EQ(r.Start(), RunStart::kResume);
  fs::remove_all(r.dir);
  fs::remove_all(r.db);
}

TEST(RunManifest, FingerprintsFollowTheContent) {
  const std::string dir = test::MakeTempDir("fingerprint");
  WriteFileAtomic(dir + "/a", std::string(1 << 21, 'x') + "tail");  // more than one read chunk
  WriteFileAtomic(dir + "/b", std::string(1 << 21, 'x') + "tail");
  WriteFileAtomic(dir + "/c", std::string(1 << 21, 'x') + "tall");
  EXPECT_EQ(FileFingerprint(dir + "/a")["hash"], FileFingerprint(dir + "/b")["hash"]);
  EXPECT_NE(FileFingerprint(dir + "/a")["hash"], FileFingerprint(dir + "/c")["hash"]);
  EXPECT_EQ(FileFingerprint(dir + "/a")["bytes"], (1u << 21) + 4);
  EXPECT_NE(HashBytes("ab"), HashBytes("ab\0"s));
  EXPECT_NE(HashBytes(""), HashBytes(std::string(8, '\0')));
  EXPECT_HAS(ErrorOf([&] { InputFingerprint(dir + "/missing"); }), "missing' does not exist");
  EXPECT_TRUE(InputFingerprint("").is_null());
  fs::remove_all(dir);
}

}  // namespace
}  // namespace rim
