// Issue 17, through the real CLI on a tiny rendered world:
//   - item 2: `rim train pretrain` resumes only the request that started its --out (another --lr,
//     --seed, --size or --db is refused naming it, nothing written; --overwrite starts over), and
//     refuses an --out another command is writing into
//   - item 3: an index records the views it was built from; localize refuses it after views.csv
//     is reordered or an image changes, and `rim index` refuses an index folder in use
#include <gtest/gtest.h>

#include <unistd.h>

#include <algorithm>
#include <filesystem>
#include <functional>
#include <limits>
#include <sstream>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "data/commands.h"
#include "data/core/check.h"
#include "data/core/fs.h"
#include "data/core/lock.h"
#include "data/db/database.h"
#include "data/db/queries.h"
#include "data/mesh/world.h"
#include "infer/localize/build_index.h"
#include "infer/nets/commands.h"
#include "infer/nets/vpr_model.h"
#include "infer/weights/safetensors.h"
#include "infer/weights/state_dict.h"
#include "infer/localize/commands.h"
#include "infer/retrieval/index.h"
#include "tests/cli_util.h"
#include "tests/test_util.h"
#include "train/commands.h"
#include "train/retriever.h"
#include "train/teacher_commands.h"

namespace rim {
namespace {
namespace fs = std::filesystem;

#define EXPECT_HAS(text, words) \
  EXPECT_NE((text).find(words), std::string::npos) << "message: " << (text)

std::string Pid() { return "PID " + std::to_string(::getpid()); }

const std::vector<std::string> kWorld = {
    "--mesh", "synthetic:train", "--world-size", "180",      "--world-texel",
    "0.5",    "--width",         "64",           "--height", "48"};

std::vector<std::string> Cat(std::vector<std::string> a, const std::vector<std::string>& b) {
  a.insert(a.end(), b.begin(), b.end());
  return a;
}

// A 3 x 3 grid with four yaws (nine places of four views) rendered once for the suite.
const std::string& TinyDb(int variant = 0) {
  static std::string dbs[2];
  if (dbs[variant].empty()) {
    dbs[variant] = test::MakeTempDir("rob-train-db");
    const std::string e = test::CommandError(
        &AddDataCommands,
        Cat(Cat({"render"}, kWorld),
            {"--spacing", "40", "--extent", "40", "--altitudes", variant ? "600" : "560",
             "--pitches", "-90", "--yaws", "0,90,180,270", "--out", dbs[variant]}));
    EXPECT_EQ(e, "");
  }
  return dbs[variant];
}

// `rim train pretrain` on the tiny database; `more` (flag value pairs or lone flags) replaces or
// adds options.
std::string Train(const std::vector<std::string>& more) {
  std::vector<std::string> a = {"train",
                                "pretrain",
                                "--model",
                                "tiny",
                                "--places-per-batch",
                                "2",
                                "--images-per-place",
                                "2",
                                "--max-steps",
                                "2",
                                "--checkpoint-every",
                                "1",
                                "--size",
                                "56"};
  for (size_t i = 0; i < more.size(); ++i) {
    const bool has_value = i + 1 < more.size() && more[i + 1].rfind("--", 0) != 0;
    auto at = std::find(a.begin(), a.end(), more[i]);
    if (has_value && at != a.end() && more[i] != "--db") {
      *(at + 1) = more[i + 1];
    } else {
      a.push_back(more[i]);
      if (has_value) a.push_back(more[i + 1]);
    }
    if (has_value) ++i;
  }
  return test::CommandError(&AddTrainCommands, a);
}

TEST(TrainResume, AnotherRequestIsRefusedNamingItAndNothingIsWritten) {
  const std::string out = test::MakeTempDir("rob-train") + "/run";
  ASSERT_EQ(Train({"--db", TinyDb(), "--out", out}), "");
  ASSERT_TRUE(fs::exists(out + "/run.json"));
  const std::string checkpoint = ReadFileToString(out + "/last.safetensors");
  const std::string manifest = ReadFileToString(out + "/run.json");
  const std::string log = ReadFileToString(out + "/pretrain_log.jsonl");

  std::string e = Train({"--db", TinyDb(), "--out", out, "--lr", "0.001"});
  EXPECT_HAS(e, "cannot resume '" + out + "'");
  EXPECT_HAS(e, "option lr: 0.0001 before, 0.001 now");
  EXPECT_HAS(e, "--overwrite");
  EXPECT_HAS(Train({"--db", TinyDb(), "--out", out, "--seed", "3"}),
             "option seed: 0 before, 3 now");
  EXPECT_HAS(Train({"--db", TinyDb(), "--out", out, "--size", "84"}),
             "option size: 56 before, 84 now");
  e = Train({"--db", TinyDb(1), "--out", out});
  EXPECT_HAS(e, "input --db[0] views.csv: '" + TinyDb(1) + "' differs from '" + TinyDb() + "'");
  EXPECT_HAS(Train({"--db", TinyDb(), "--db", TinyDb(1), "--out", out}), "input --db[1]");
  EXPECT_EQ(ReadFileToString(out + "/last.safetensors"), checkpoint);
  EXPECT_EQ(ReadFileToString(out + "/run.json"), manifest);
  EXPECT_EQ(ReadFileToString(out + "/pretrain_log.jsonl"), log);

  // The same request resumes (options that do not change the result may differ).
  EXPECT_EQ(Train({"--db", TinyDb(), "--out", out, "--checkpoint-every", "5"}), "");
  // --overwrite starts over with the new request.
  EXPECT_EQ(Train({"--db", TinyDb(), "--out", out, "--lr", "0.001", "--overwrite"}), "");
  EXPECT_NE(ReadFileToString(out + "/run.json").find("0.001"), std::string::npos);
  EXPECT_EQ(Train({"--db", TinyDb(), "--out", out, "--lr", "0.001"}), "");
  fs::remove_all(fs::path(out).parent_path());
}

TEST(TrainResume, AnOutputFolderInUseIsRefused) {
  const std::string out = test::MakeTempDir("rob-train-busy");
  const OutputLock other = OutputLock::Folder(out, "rim train pretrain");
  EXPECT_HAS(Train({"--db", TinyDb(), "--out", out}),
             "'" + out + "' is in use by " + Pid() + " (rim train pretrain)");
  EXPECT_FALSE(fs::exists(out + "/run.json"));
  EXPECT_FALSE(fs::exists(out + "/last.safetensors"));
  fs::remove_all(out);
}

// ---- the index and the views it was built from (item 3) ----

struct Indexed {
  std::string db, queries;
};

// A copy of the tiny database with a sift index, and two query images.
Indexed MakeIndexed() {
  Indexed x;
  x.db = test::MakeTempDir("rob-index-db");
  fs::copy(TinyDb(), x.db, fs::copy_options::recursive | fs::copy_options::overwrite_existing);
  EXPECT_EQ(test::CommandError(&AddLocalizeCommands,
                               {"index", "--db", x.db, "--backend", "sift", "--retriever-model",
                                "tiny", "--size", "56", "--keypoints", "64"}),
            "");
  x.queries = test::MakeTempDir("rob-index-q");
  EXPECT_EQ(test::CommandError(&AddDataCommands,
                               Cat(Cat({"queries"}, kWorld), {"--num", "2", "--out", x.queries})),
            "");
  return x;
}

std::string Localize(const Indexed& x, const std::string& out) {
  return test::CommandError(
      &AddLocalizeCommands,
      {"localize", "--db", x.db, "--queries", x.queries, "--backend", "sift", "--retriever-model",
       "tiny", "--size", "56", "--keypoints", "64", "--out", out});
}

TEST(IndexViews, ReorderedViewsCsvIsRefused) {
  const Indexed x = MakeIndexed();
  const std::string out = x.queries + "/poses.jsonl";
  ASSERT_EQ(Localize(x, out), "");
  // Reverse the data rows of views.csv (the issue: exit 0, other Top-K, worse poses).
  std::istringstream in(ReadFileToString(x.db + "/views.csv"));
  std::string header, line;
  std::getline(in, header);
  std::vector<std::string> rows;
  while (std::getline(in, line)) rows.push_back(line);
  std::reverse(rows.begin(), rows.end());
  std::string csv = header + "\n";
  for (const auto& r : rows) csv += r + "\n";
  WriteFileAtomic(x.db + "/views.csv", csv);
  fs::remove(out);
  const std::string e = Localize(x, out);
  EXPECT_HAS(e, "was built from other views");
  EXPECT_HAS(e, "row 2 of " + x.db + "/views.csv");
  EXPECT_HAS(e, "reordered");
  EXPECT_HAS(e, "rim index --overwrite");
  EXPECT_FALSE(fs::exists(out));
  fs::remove_all(x.db);
  fs::remove_all(x.queries);
}

TEST(IndexViews, ChangedImageIsRefusedACopiedDatabaseIsNot) {
  const Indexed x = MakeIndexed();
  const ReferenceDb db = ReferenceDb::Open(x.db);
  const std::string dir = localize::DefaultIndexDir(x.db, "sift");
  localize::CheckIndexViews(retrieval::DatabaseIndex::Open(dir), db);  // as built
  // A copy (new modification times, same bytes) still passes: the hash decides.
  const std::string image = db.Path(db.views()[4].image);
  const std::string bytes = ReadFileToString(image);
  fs::remove(image);
  WriteFileAtomic(image, bytes);
  fs::last_write_time(image, fs::last_write_time(image) + std::chrono::hours(1));
  localize::CheckIndexViews(retrieval::DatabaseIndex::Open(dir), db);
  // Another picture under the same name.
  cv::Mat m = cv::imread(image);
  cv::rectangle(m, {10, 10}, {40, 30}, cv::Scalar(0, 0, 255), -1);
  cv::imwrite(image, m);
  std::string e;
  try {
    localize::CheckIndexViews(retrieval::DatabaseIndex::Open(dir), db);
  } catch (const Error& err) {
    e = err.what();
  }
  EXPECT_HAS(e, "the image '" + image + "' of view " + db.views()[4].id +
                    " changed after the index was built");
  EXPECT_HAS(Localize(x, x.queries + "/poses.jsonl"), "changed after the index was built");
  // Resuming the index over the changed view is refused too (its part holds the old one).
  EXPECT_HAS(test::CommandError(&AddLocalizeCommands,
                                {"index", "--db", x.db, "--backend", "sift", "--retriever-model",
                                 "tiny", "--size", "56", "--keypoints", "64"}),
             "belongs to another index build");
  EXPECT_EQ(test::CommandError(&AddLocalizeCommands,
                               {"index", "--db", x.db, "--backend", "sift", "--retriever-model",
                                "tiny", "--size", "56", "--keypoints", "64", "--overwrite"}),
            "");
  EXPECT_EQ(Localize(x, x.queries + "/poses2.jsonl"), "");
  fs::remove_all(x.db);
  fs::remove_all(x.queries);
}

// Issue 30, item 3: bytes changed in place with the size and the modification time kept
// (`touch -r`) pass the size/time check. Each image's content hash is compared once per process
// (the index was built by this one, which hashed every image then and trusts an unchanged stamp);
// --verify-index hashes every image again.
TEST(IndexViews, VerifyIndexComparesContentHashes) {
  const Indexed x = MakeIndexed();
  const ReferenceDb db = ReferenceDb::Open(x.db);
  const std::string dir = localize::DefaultIndexDir(x.db, "sift");
  const std::string image = db.Path(db.views()[3].image);
  const auto mtime = fs::last_write_time(image);
  std::string bytes = ReadFileToString(image);
  bytes[bytes.size() / 2] = static_cast<char>(bytes[bytes.size() / 2] ^ 0x5a);
  WriteFileAtomic(image, bytes);
  fs::last_write_time(image, mtime);
  localize::CheckIndexViews(retrieval::DatabaseIndex::Open(dir), db);  // size and time agree
  const std::string e = test::ErrorOf([&] {
    localize::CheckIndexViews(retrieval::DatabaseIndex::Open(dir), db, /*compare_hashes=*/true);
  });
  EXPECT_HAS(e, "the image '" + image + "' of view " + db.views()[3].id +
                    " changed after the index was built");
  EXPECT_HAS(e, "other contents");
  // A process that has not hashed the image compares its hash without being asked: the same
  // database copied to another folder with every modification time kept.
  const std::string copy = test::MakeTempDir("rob-index-copy");
  fs::copy(x.db, copy, fs::copy_options::recursive | fs::copy_options::overwrite_existing);
  const ReferenceDb copied = ReferenceDb::Open(copy);
  for (size_t i = 0; i < copied.views().size(); ++i) {
    fs::last_write_time(copied.Path(copied.views()[i].image),
                        fs::last_write_time(db.Path(db.views()[i].image)));
  }
  EXPECT_HAS(test::CommandError(&AddLocalizeCommands,
                                {"localize", "--db", copy, "--queries", x.queries, "--backend",
                                 "sift", "--retriever-model", "tiny", "--size", "56", "--keypoints",
                                 "64", "--out", x.queries + "/copy.jsonl"}),
             "the image '" + copied.Path(copied.views()[3].image) + "' of view " +
                 db.views()[3].id + " changed after the index was built");
  EXPECT_FALSE(fs::exists(x.queries + "/copy.jsonl"));
  fs::remove_all(copy);
  const std::string out = x.queries + "/poses.jsonl";
  EXPECT_HAS(test::CommandError(&AddLocalizeCommands,
                                {"localize", "--db", x.db, "--queries", x.queries, "--backend",
                                 "sift", "--retriever-model", "tiny", "--size", "56", "--keypoints",
                                 "64", "--out", out, "--verify-index"}),
             "changed after the index was built");
  EXPECT_FALSE(fs::exists(out));
  fs::remove_all(x.db);
  fs::remove_all(x.queries);
}

// Issue 30, item 10: a teacher --batch larger than the pairs file trains on every pair per step
// and says so (it printed "batch 1000000" for a step of the file's pairs).
TEST(TeacherBatch, ABatchLargerThanThePairsIsReportedAsEveryPair) {
  const std::string dir = test::MakeTempDir("rob-teacher-batch");
  const std::string pairs = dir + "/pairs.csv";
  ASSERT_EQ(test::CommandError(&AddDataCommands,
                               {"pairs", "--db", TinyDb(), "--out", pairs, "--max-pairs", "5"}),
            "");
  const std::vector<std::string> run = {
      "train",       "teacher", "--pairs",     pairs, "--height",           "56",
      "--width",     "56",      "--keypoints", "32",  "--detector-targets", "16",
      "--max-steps", "1",       "--batch"};
  testing::internal::CaptureStdout();
  std::string e =
      test::CommandError(&AddTeacherCommands, Cat(run, {"1000000", "--out", dir + "/run"}));
  std::string out = testing::internal::GetCapturedStdout();
  EXPECT_EQ(e, "");
  EXPECT_HAS(out, "teacher: 1 steps on 5 pairs");
  EXPECT_HAS(out, "(batch 5 = every pair: --batch 1000000 is more)");
  // A batch the file holds is reported as it is.
  testing::internal::CaptureStdout();
  e = test::CommandError(&AddTeacherCommands, Cat(run, {"2", "--out", dir + "/run2"}));
  out = testing::internal::GetCapturedStdout();
  EXPECT_EQ(e, "");
  EXPECT_HAS(out, "(batch 2)");
  fs::remove_all(dir);
}

TEST(IndexViews, IndexFolderInUseIsRefused) {
  const std::string db = test::MakeTempDir("rob-index-busy");
  fs::copy(TinyDb(), db, fs::copy_options::recursive);
  const OutputLock other = OutputLock::Folder(db + "/index-sift", "rim index");
  EXPECT_HAS(
      test::CommandError(&AddLocalizeCommands, {"index", "--db", db, "--backend", "sift",
                                                "--retriever-model", "tiny", "--size", "56"}),
      "'" + db + "/index-sift' is in use by " + Pid() + " (rim index)");
  EXPECT_FALSE(fs::exists(db + "/index-sift/index.json"));
  fs::remove_all(db);
}

// ---- silent values (item 6), the torch side ----

TEST(SilentValues, NonFiniteWeightsAreRefusedAtLoadNamingTheTensors) {
  const std::string dir = test::MakeTempDir("rob-nan");
  nets::VprModel model(nets::VprModelConfig::Preset("tiny"));
  weights::TensorMap state = weights::StateDict(*model);
  std::string poisoned;
  {
    torch::NoGradGuard ng;
    for (const auto& [name, t] : state.items()) {
      if (t.is_floating_point() && t.numel() > 4 && poisoned.empty()) {
        poisoned = name;
        at::Tensor w = t;
        w.view({-1})[0] = std::numeric_limits<float>::quiet_NaN();
        w.view({-1})[1] = std::numeric_limits<float>::infinity();
      }
    }
  }
  train::SaveModel(dir + "/nan.safetensors", model);
  std::string e;
  try {
    train::LoadModel(dir + "/nan.safetensors");
  } catch (const Error& err) {
    e = err.what();
  }
  EXPECT_HAS(e, "cannot load " + dir + "/nan.safetensors");
  EXPECT_HAS(e, "non-finite weights (NaN or Inf)");
  EXPECT_HAS(e, poisoned + " (2 of ");
  // The encode command reads weights through the other loader: refused the same way.
  cv::imwrite(dir + "/a.png", cv::Mat(56, 56, CV_8UC3, cv::Scalar(10, 20, 30)));
  e = test::CommandError(&AddNetsCommands, {"encode", "--weights", dir + "/nan.safetensors",
                                            "--images", dir, "--out", dir + "/d.safetensors"});
  EXPECT_HAS(e, "non-finite weights");
  EXPECT_FALSE(fs::exists(dir + "/d.safetensors"));
  fs::remove_all(dir);
}

TEST(SilentValues, AbsurdModelConfigIsRefusedNamingTheFile) {
  const std::string dir = test::MakeTempDir("rob-config-depth");
  nets::VprModel model(nets::VprModelConfig::Preset("tiny"));
  nlohmann::json config = model->config().ToJson();
  config["backbone"]["model"]["depth"] = 100000;  // built for 29 s until memory ran out
  weights::WriteSafetensors(dir + "/deep.safetensors", weights::StateDict(*model),
                            {{"config", config.dump()}});
  std::string e;
  try {
    train::LoadModel(dir + "/deep.safetensors");
  } catch (const Error& err) {
    e = err.what();
  }
  EXPECT_HAS(e, dir + "/deep.safetensors: ");
  EXPECT_HAS(e, "DINOv2 config out of range (depth 100000 <= 256");
  fs::remove_all(dir);
}

TEST(SilentValues, SizesAndCountsAreRangeChecked) {
  for (const char* size : {"0", "-14", "100"}) {
    EXPECT_HAS(
        test::CommandError(&AddNetsCommands, {"encode", "--images", "/nonexistent", "--out",
                                              "/nonexistent/d", "--model", "tiny", "--size", size}),
        std::string("--size must be a positive multiple of 14, got ") + size);
  }
  const std::vector<std::string> loc = {"localize",
                                        "--db",
                                        "/nonexistent/db",
                                        "--queries",
                                        "/nonexistent/q",
                                        "--out",
                                        "/nonexistent/o.jsonl",
                                        "--retriever-model",
                                        "tiny"};
  auto with = [&](std::vector<std::string> a, const std::vector<std::string>& more) {
    a.insert(a.end(), more.begin(), more.end());
    return test::CommandError(&AddLocalizeCommands, a);
  };
  EXPECT_HAS(with(loc, {"--limit", "-1"}), "--limit must be 0 (all queries) or more, got -1");
  EXPECT_HAS(with(loc, {"--k", "0"}), "--k must be at least 1");
  EXPECT_HAS(with(loc, {"--size", "-14"}), "--size must be a positive multiple of 14, got -14");
  EXPECT_FALSE(fs::exists("/nonexistent"));
}

std::string Config(const std::string& json) {
  const std::string path = test::MakeTempDir("rob-config") + "/config.json";
  WriteFileAtomic(path, json);
  return path;
}

TEST(SilentValues, ConfigIntegersDoNotWrapOrTruncate) {
  const std::vector<std::string> stage2 = {"train",      "stage2",
                                           "--weights",  "/nonexistent/w.safetensors",
                                           "--triplets", "/nonexistent/t.csv",
                                           "--queries",  "/nonexistent/q.csv",
                                           "--gallery",  "/nonexistent/g",
                                           "--out",      "/nonexistent/out",
                                           "--config"};
  auto run = [&](const std::string& json) {
    std::vector<std::string> a = stage2;
    a.push_back(Config(json));
    return test::CommandError(&AddTrainCommands, a);
  };
  EXPECT_HAS(run(R"({"batch": 4294967304})"),
             "\"batch\" is out of range (-2147483648 to 2147483647), got 4294967304");
  EXPECT_HAS(run(R"({"batch": 8.7})"), "\"batch\" must be a whole number, got 8.7");
  EXPECT_HAS(run(R"({"batch": -3})"), "batch > 0 (-3 vs 0): batch must be positive");
  EXPECT_HAS(run(R"({"seed": -1})"),
             "\"seed\" is out of range (0 to 18446744073709551615), got -1");
  EXPECT_HAS(run(R"({"lr": "fast"})"), "\"lr\" must be a number");
  EXPECT_HAS(run(R"({"linear_schedule": 1})"), "\"linear_schedule\" must be true or false");
  EXPECT_HAS(run(R"([1, 2])"), "a JSON config is an object");
  EXPECT_HAS(run(R"({"batch": 4294967304})"), "config.json: ");  // names the file
  EXPECT_FALSE(fs::exists("/nonexistent"));
}

TEST(PerQueryFailures, AnUnreadableQueryIsThatQuerysFailure) {
  const Indexed x = MakeIndexed();
  const std::vector<QueryRow> queries = ReadQueriesCsv(x.queries + "/queries.csv");
  ASSERT_EQ(queries.size(), 2u);
  const std::string image = x.queries + "/" + queries[0].image;
  const std::string bytes = ReadFileToString(image);
  WriteFileAtomic(image, bytes.substr(0, bytes.size() / 2));  // a truncated JPEG
  const std::string out = x.queries + "/poses.jsonl";
  ASSERT_EQ(Localize(x, out), "");
  std::istringstream lines(ReadFileToString(out));
  std::string first, second;
  ASSERT_TRUE(std::getline(lines, first));
  ASSERT_TRUE(std::getline(lines, second));  // the run went on after the failure
  EXPECT_HAS(first, "\"ok\":false");
  EXPECT_HAS(first, "is truncated or corrupt");
  EXPECT_HAS(first, queries[0].image);
  EXPECT_EQ(second.find("truncated"), std::string::npos) << second;
  fs::remove_all(x.db);
  fs::remove_all(x.queries);
}

// Issue 30, item 3: a queries.csv row declaring 640x480 for a 64x48 image used to rescale the
// intrinsics (the pose moved ~190 m); it is that query's failure, naming both sizes.
TEST(PerQueryFailures, ADeclaredSizeOtherThanTheImagesIsThatQuerysFailure) {
  const Indexed x = MakeIndexed();
  std::vector<QueryRow> queries = ReadQueriesCsv(x.queries + "/queries.csv");
  ASSERT_EQ(queries.size(), 2u);
  ASSERT_EQ(queries[0].camera.width, 64);
  queries[0].camera.width = 640;
  queries[0].camera.height = 480;
  WriteQueriesCsv(x.queries + "/queries.csv", queries);
  const std::string out = x.queries + "/poses.jsonl";
  ASSERT_EQ(Localize(x, out), "");
  std::istringstream lines(ReadFileToString(out));
  std::string first, second;
  ASSERT_TRUE(std::getline(lines, first));
  ASSERT_TRUE(std::getline(lines, second));
  EXPECT_HAS(first, "\"ok\":false");
  EXPECT_HAS(first, "is 64x48 but its row declares 640x480");
  EXPECT_EQ(second.find("size mismatch"), std::string::npos) << second;
  fs::remove_all(x.db);
  fs::remove_all(x.queries);
}

}  // namespace
}  // namespace rim
