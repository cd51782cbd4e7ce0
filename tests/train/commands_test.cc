// `rim train ...` through the real CLI: options a trainer would not read are refused with an
// error naming them, before any data is read (the data paths below do not exist).
#include "train/commands.h"

#include <gtest/gtest.h>

#include <CLI/CLI.hpp>

#include <string>
#include <vector>

#include "data/core/check.h"
#include "tests/cli_util.h"
#include "data/core/fs.h"
#include "tests/test_util.h"

namespace rim {
namespace {

std::string ErrorOf(const std::vector<std::string>& args) {
  return test::CommandError(&AddTrainCommands, args);
}

void ExpectRefused(const std::vector<std::string>& args, const std::string& needle) {
  test::ExpectCommandRefused(&AddTrainCommands, args, needle);
}

std::vector<std::string> Distill(const std::vector<std::string>& more) {
  std::vector<std::string> a = {
      "train", "distill", "--teacher-config", "tiny",  "--model",
      "tiny",  "--db",    "/nonexistent/db",  "--out", "/nonexistent/out"};
  a.insert(a.end(), more.begin(), more.end());
  return a;
}
std::vector<std::string> Stage1(const std::vector<std::string>& more) {
  std::vector<std::string> a = {"train",       "stage1",
                                "--model",     "tiny",
                                "--queries",   "/nonexistent/q.csv",
                                "--positives", "/nonexistent/p",
                                "--out",       "/nonexistent/out"};
  a.insert(a.end(), more.begin(), more.end());
  return a;
}

std::string Config(const std::string& json) {
  const std::string path = test::MakeTempDir("train-config") + "/config.json";
  WriteFileAtomic(path, json);
  return path;
}

TEST(TrainCommands, DistillRefusesFreezeOptions) {
  ExpectRefused(Distill({"--freeze", "last_blocks"}), "--freeze does not apply");
  ExpectRefused(Distill({"--freeze-blocks", "2"}), "--freeze-blocks does not apply");
  ExpectRefused(Distill({"--config", Config(R"({"freeze": "all"})")}), "unknown option 'freeze'");
  ExpectRefused(Distill({"--config", Config(R"({"freeze_blocks": 4})")}),
                "unknown option 'freeze_blocks'");
}

TEST(TrainCommands, JsonWidthMustEqualHeight) {
  ExpectRefused(Stage1({"--config", Config(R"({"height": 224, "width": 112})")}),
                "\"width\" 112 differs");
  ExpectRefused(Stage1({"--config", Config(R"({"width": 224})")}), "\"width\" 224 differs");
  ExpectRefused(Distill({"--config", Config(R"({"height": 112, "width": 56})")}),
                "inputs are square");
  // Equal sides pass the config (the run then fails on the missing data, not on the config).
  const std::string e = ErrorOf(Stage1({"--config", Config(R"({"height": 112, "width": 112})")}));
  EXPECT_EQ(e.find("width"), std::string::npos) << e;
}

TEST(TrainCommands, ConfigKeysOfAnotherStageAreRefused) {
  ExpectRefused(Stage1({"--config", Config(R"({"margin": 0.3})")}), "unknown option 'margin'");
  ExpectRefused(Stage1({"--config", Config(R"({"lambda_mse": 1.0})")}),
                "unknown option 'lambda_mse'");
  ExpectRefused(Distill({"--config", Config(R"({"lambda_d": 0.5})")}), "unknown option 'lambda_d'");
}

TEST(TrainCommands, ContradictoryModelSourcesAreRefused) {
  ExpectRefused(Distill({"--student", "s.safetensors", "--student-config", "tiny"}),
                "--student-config (a fresh layout) does not apply");
  ExpectRefused(Distill({"--teacher-dinov2", "v.pth"}),
                "--teacher-dinov2 is the DINOv2 of --teacher");
  ExpectRefused(Stage1({"--weights", "w.safetensors"}), "--model tiny builds a random-init model");
}

}  // namespace
}  // namespace rim
