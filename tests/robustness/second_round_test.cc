// Issue 30, second round, the torch-side commands (in-process): each case is a command line, the
// words of its refusal, and nothing written.
//   - item 2: match, eval-matching, export, encode and pack hold the output lock; a teacher run
//     that fails on its inputs before its first checkpoint leaves no run.json
//   - item 3: --size 0 / -14 refused by export and match (they built 322 / 518 px silently); pack
//     refuses NaN weights and validates the --meta keys the loaders read
//   - item 4: export --out x.onnx without --format onnx is refused before it writes an archive
//   - item 10: the teacher refuses an empty --val-pairs and takes --linear-schedule
//   - item 13: eval-matching refuses a --size / --keypoints its exported archive does not have
#include <gtest/gtest.h>

#include <ATen/ATen.h>
#include <unistd.h>

#include <filesystem>
#include <limits>
#include <string>
#include <vector>

#include "data/core/fs.h"
#include "data/core/lock.h"
#include "infer/export/commands.h"
#include "infer/localize/matching_commands.h"
#include "infer/match/commands.h"
#include "infer/nets/commands.h"
#include "infer/weights/commands.h"
#include "infer/weights/safetensors.h"
#include "infer/weights/tensor_map.h"
#include "tests/cli_util.h"
#include "tests/test_util.h"
#include "train/teacher_commands.h"

namespace rim {
namespace {
namespace fs = std::filesystem;

#define EXPECT_HAS(text, words) \
  EXPECT_NE((text).find(words), std::string::npos) << "message: " << (text)

std::string InUse(const std::string& what, const std::string& command) {
  return what + " is in use by PID " + std::to_string(::getpid()) + " (" + command + ")";
}

// ---- item 3: sizes ----

TEST(SecondRoundSizes, ExportAndMatchRefuseANonPositiveSize) {
  const std::string dir = test::MakeTempDir("round2-size");
  for (const char* size : {"0", "-14"}) {
    EXPECT_HAS(test::CommandError(&AddExportCommands, {"export", "--out", dir + "/rim.pt",
                                                       "--preset", "tiny", "--size", size}),
               std::string("rim export: --size must be positive, got ") + size);
    EXPECT_HAS(test::CommandError(&AddMatchCommands,
                                  {"match", "--image-a", dir + "/a.png", "--image-b",
                                   dir + "/b.png", "--out", dir + "/m", "--size", size}),
               std::string("rim match: --size must be positive, got ") + size);
  }
  EXPECT_HAS(test::CommandError(&AddMatchCommands,
                                {"match", "--image-a", dir + "/a.png", "--image-b", dir + "/b.png",
                                 "--out", dir + "/m", "--size", "0", "--height", "56"}),
             "--size sets both sides");
  EXPECT_FALSE(fs::exists(dir + "/rim.pt"));
  EXPECT_FALSE(fs::exists(dir + "/m"));
  fs::remove_all(dir);
}

TEST(SecondRoundSizes, ExportToAnOnnxNameNeedsTheOnnxFormat) {
  const std::string dir = test::MakeTempDir("round2-onnx-name");
  EXPECT_HAS(test::CommandError(&AddExportCommands,
                                {"export", "--out", dir + "/x.onnx", "--preset", "tiny"}),
             "names an ONNX file but --format is torchscript");
  EXPECT_FALSE(fs::exists(dir + "/x.onnx"));
  fs::remove_all(dir);
}

// ---- item 2: every writer holds the output lock ----

TEST(SecondRoundLocks, MatchExportEncodeAndPackRefuseAnOutputInUse) {
  const std::string dir = test::MakeTempDir("round2-locks");
  {
    const OutputLock other = OutputLock::Folder(dir + "/m", "rim match");
    EXPECT_HAS(test::CommandError(&AddMatchCommands,
                                  {"match", "--image-a", dir + "/a.png", "--image-b",
                                   dir + "/b.png", "--out", dir + "/m", "--preset", "tiny"}),
               InUse("'" + dir + "/m'", "rim match"));
  }
  {
    const OutputLock other = OutputLock::File(dir + "/rim.pt", "rim export");
    EXPECT_HAS(test::CommandError(&AddExportCommands,
                                  {"export", "--out", dir + "/rim.pt", "--preset", "tiny"}),
               InUse("'" + dir + "/rim.pt'", "rim export"));
    EXPECT_FALSE(fs::exists(dir + "/rim.pt"));
  }
  {
    const OutputLock other = OutputLock::File(dir + "/model.safetensors", "rim export");
    EXPECT_HAS(test::CommandError(&AddExportCommands,
                                  {"export", "--out", dir + "/rim2.pt", "--preset", "tiny",
                                   "--save-model", dir + "/model.safetensors"}),
               InUse("'" + dir + "/model.safetensors'", "rim export"));
    EXPECT_FALSE(fs::exists(dir + "/rim2.pt"));
  }
  {
    fs::create_directories(dir + "/images");
    const OutputLock other = OutputLock::File(dir + "/d.safetensors", "rim encode");
    EXPECT_HAS(test::CommandError(&AddNetsCommands,
                                  {"encode", "--images", dir + "/images", "--model", "tiny",
                                   "--size", "56", "--out", dir + "/d.safetensors"}),
               InUse("'" + dir + "/d.safetensors'", "rim encode"));
  }
  {
    weights::TensorMap t;
    t.Set("w", at::ones({2, 2}));
    weights::WriteSafetensors(dir + "/in.safetensors", t);
    const OutputLock other = OutputLock::File(dir + "/out.safetensors", "rim pack");
    EXPECT_HAS(test::CommandError(&AddWeightsCommands, {"pack", "--in", dir + "/in.safetensors",
                                                        "--out", dir + "/out.safetensors"}),
               InUse("'" + dir + "/out.safetensors'", "rim pack"));
    EXPECT_FALSE(fs::exists(dir + "/out.safetensors"));
  }
  fs::remove_all(dir);
}

TEST(SecondRoundLocks, EvalMatchingRefusesAReportFolderInUseAndItsOwnInputs) {
  const std::string dir = test::MakeTempDir("round2-eval-matching");
  fs::create_directories(dir + "/db");
  WriteFileAtomic(dir + "/db/views.csv", "id,image\n");
  const std::string pairs = dir + "/pairs.csv";
  WriteFileAtomic(pairs,
                  "id_a,image_a,coords_a,id_b,image_b,coords_b,overlap,overlap_ab,overlap_ba,"
                  "angle_deg,distance_m\n"
                  "v0,db/images/v0.png,db/coords/v0.rcm,v1,db/images/v1.png,db/coords/v1.rcm,0.5,"
                  "0.5,0.6,10,20\n");
  const std::vector<std::string> base = {"eval-matching", "--pairs", pairs, "--compare", "sift"};
  auto with = [&](const std::string& report) {
    std::vector<std::string> a = base;
    a.push_back("--report");
    a.push_back(report);
    return a;
  };
  {
    const OutputLock other = OutputLock::Folder(dir + "/report", "rim eval-matching");
    EXPECT_HAS(test::CommandError(&AddMatchingEvalCommands, with(dir + "/report")),
               InUse("'" + dir + "/report'", "rim eval-matching"));
    EXPECT_FALSE(fs::exists(dir + "/report/report.json"));
  }
  // The report folder may not be the pairs file.
  EXPECT_HAS(test::CommandError(&AddMatchingEvalCommands, with(pairs)), "is its input");
  // A self-pair is refused by the reader before anything is written.
  WriteFileAtomic(pairs,
                  "id_a,image_a,coords_a,id_b,image_b,coords_b,overlap,overlap_ab,overlap_ba,"
                  "angle_deg,distance_m\n"
                  "v0,db/images/v0.png,db/coords/v0.rcm,v0,db/images/v0.png,db/coords/v0.rcm,0.5,"
                  "0.5,0.6,10,20\n");
  EXPECT_HAS(test::CommandError(&AddMatchingEvalCommands, with(dir + "/r2")),
             "pairs view v0 with itself");
  EXPECT_FALSE(fs::exists(dir + "/r2"));
  fs::remove_all(dir);
}

// Item 13: an archive exported at 56 px used to override --size 112 --keypoints 500 with an
// info line; an explicit size or count it does not have is refused.
TEST(SecondRoundSizes, EvalMatchingRefusesASizeTheArchiveDoesNotHave) {
  const std::string dir = test::MakeTempDir("round2-eval-archive");
  const std::string archive = dir + "/rim.pt";
  ASSERT_EQ(test::CommandError(&AddExportCommands,
                               {"export", "--preset", "tiny", "--size", "56", "--num-keypoints",
                                "32", "--no-check", "--out", archive}),
            "");
  fs::create_directories(dir + "/db");
  WriteFileAtomic(dir + "/db/views.csv", "id,image\n");
  const std::string pairs = dir + "/pairs.csv";
  WriteFileAtomic(pairs,
                  "id_a,image_a,coords_a,id_b,image_b,coords_b,overlap,overlap_ab,overlap_ba,"
                  "angle_deg,distance_m\n"
                  "v0,db/images/v0.png,db/coords/v0.rcm,v1,db/images/v1.png,db/coords/v1.rcm,0.5,"
                  "0.5,0.6,10,20\n");
  const std::vector<std::string> base = {"eval-matching", "--pairs",  pairs,
                                         "--compare",     "rim",      "--rim-model",
                                         archive,         "--report", dir + "/report"};
  std::vector<std::string> size = base, keypoints = base;
  size.insert(size.end(), {"--size", "112"});
  keypoints.insert(keypoints.end(), {"--keypoints", "500"});
  EXPECT_HAS(test::CommandError(&AddMatchingEvalCommands, size),
             "fixes the input at 56x56, not --size 112");
  EXPECT_HAS(test::CommandError(&AddMatchingEvalCommands, keypoints),
             "fixes 32 keypoints, not --keypoints 500");
  EXPECT_FALSE(fs::exists(dir + "/report/report.json"));
  fs::remove_all(dir);
}

// ---- item 2: a teacher run that fails on its inputs leaves no run.json ----

TEST(SecondRoundRuns, ATeacherRunFailingOnItsInputsLeavesNoRunJson) {
  const std::string dir = test::MakeTempDir("round2-teacher");
  fs::create_directories(dir + "/db");
  WriteFileAtomic(dir + "/db/views.csv", "id,image\n");
  const std::string pairs = dir + "/pairs.csv", out = dir + "/run";
  WriteFileAtomic(pairs,
                  "id_a,image_a,coords_a,id_b,image_b,coords_b,overlap,overlap_ab,overlap_ba,"
                  "angle_deg,distance_m\n"
                  "v0,db/images/v0.png,db/coords/v0.rcm,v0,db/images/v0.png,db/coords/v0.rcm,0.5,"
                  "0.5,0.6,10,20\n");
  const std::vector<std::string> run = {"train", "teacher", "--pairs", pairs, "--out", out};
  EXPECT_HAS(test::CommandError(&AddTeacherCommands, run), "pairs view v0 with itself");
  EXPECT_FALSE(fs::exists(out + "/run.json"));
  // The retry with another option fails on the same input, not as "cannot resume".
  std::vector<std::string> retry = run;
  retry.insert(retry.end(), {"--lr", "0.001"});
  const std::string e = test::CommandError(&AddTeacherCommands, retry);
  EXPECT_HAS(e, "pairs view v0 with itself");
  EXPECT_EQ(e.find("cannot resume"), std::string::npos) << e;
  fs::remove_all(dir);
}

// Item 10: an empty --val-pairs skipped validation silently; --linear-schedule (every trainer's,
// as the docs say) was refused by the teacher's parser.
TEST(SecondRoundRuns, TheTeacherRefusesAnEmptyValidationFileAndTakesTheLinearSchedule) {
  const std::string dir = test::MakeTempDir("round2-teacher-val");
  fs::create_directories(dir + "/db");
  WriteFileAtomic(dir + "/db/views.csv", "id,image\n");
  const std::string header =
      "id_a,image_a,coords_a,id_b,image_b,coords_b,overlap,overlap_ab,overlap_ba,angle_deg,"
      "distance_m\n";
  WriteFileAtomic(dir + "/pairs.csv",
                  header +
                      "v0,db/images/v0.png,db/coords/v0.rcm,v1,db/images/v1.png,db/coords/v1.rcm,"
                      "0.5,0.5,0.6,10,20\n");
  WriteFileAtomic(dir + "/val.csv", header);
  const std::string out = dir + "/run";
  EXPECT_HAS(
      test::CommandError(&AddTeacherCommands, {"train", "teacher", "--pairs", dir + "/pairs.csv",
                                               "--val-pairs", dir + "/val.csv", "--out", out}),
      "--val-pairs '" + dir + "/val.csv' holds no pairs");
  EXPECT_FALSE(fs::exists(out + "/run.json"));
  WriteFileAtomic(dir + "/self.csv",
                  header +
                      "v0,db/images/v0.png,db/coords/v0.rcm,v0,db/images/v0.png,db/coords/v0.rcm,"
                      "0.5,0.5,0.6,10,20\n");
  const std::string e = test::CommandError(
      &AddTeacherCommands, {"train", "teacher", "--pairs", dir + "/self.csv", "--out", out,
                            "--linear-schedule", "true", "--end-factor", "0.5"});
  EXPECT_EQ(e.rfind("usage:", 0), std::string::npos) << e;  // the flags parse
  EXPECT_HAS(e, "pairs view v0 with itself");
  fs::remove_all(dir);
}

// ---- item 3: pack ----

TEST(SecondRoundPack, NonFiniteWeightsAndBadMetadataAreRefused) {
  const std::string dir = test::MakeTempDir("round2-pack");
  const std::string in = dir + "/in.safetensors", out = dir + "/out.safetensors";
  weights::TensorMap t;
  t.Set("ok", at::ones({3}));
  t.Set("bad", at::tensor({1.0f, std::numeric_limits<float>::quiet_NaN()}));
  weights::WriteSafetensors(in, t, {{"model", "rim.student"}, {"config", "{}"}});
  auto pack = [&](std::vector<std::string> more) {
    std::vector<std::string> a = {"pack", "--in", in, "--out", out};
    a.insert(a.end(), more.begin(), more.end());
    return test::CommandError(&AddWeightsCommands, a);
  };
  EXPECT_HAS(pack({}), "tensor bad holds NaN or inf values; nothing written");
  EXPECT_FALSE(fs::exists(out));

  weights::TensorMap good;
  good.Set("ok", at::ones({3}));
  weights::WriteSafetensors(in, good, {{"model", "rim.student"}, {"config", "{}"}});
  EXPECT_HAS(pack({"--meta", "config=garbage"}), "'config' must be JSON");
  EXPECT_HAS(pack({"--meta", "config=[1,2]"}), "'config' must be a JSON object");
  EXPECT_HAS(pack({"--meta", "model=rim.teacher_descriptor"}), "unknown model");
  EXPECT_HAS(pack({"--meta", "model=dedode.detector"}),
             "is a rim.student checkpoint; its tensors do not become a dedode.detector");
  EXPECT_HAS(pack({"--meta", "step=-3"}), "'step' must be a non-negative integer");
  EXPECT_FALSE(fs::exists(out));
  // Known keys with good values, and keys the loaders do not read, pass.
  EXPECT_EQ(
      pack({"--meta", "config={\"a\":1}", "--meta", "recipe=demo", "--meta", "model=rim.student"}),
      "");
  const weights::SafetensorsFile f = weights::ReadSafetensors(out);
  EXPECT_EQ(f.metadata.at("recipe"), "demo");
  fs::remove_all(dir);
}

}  // namespace
}  // namespace rim
