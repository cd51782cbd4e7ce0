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
#include "train/config_flags.h"
#include "train/retriever.h"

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
  // "size" is the option's name (--size); "height", the key configs have used, is read too.
  ExpectRefused(Stage1({"--config", Config(R"({"size": 224, "width": 112})")}),
                "\"width\" 112 differs from \"size\"");
  ExpectRefused(Stage1({"--config", Config(R"({"size": 112, "height": 112})")}),
                "\"size\" and \"height\" name the same option");
  const std::string f = ErrorOf(Stage1({"--config", Config(R"({"size": 112, "width": 112})")}));
  EXPECT_EQ(f.find("width"), std::string::npos) << f;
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

void ExpectHas(const std::string& text, const std::string& needle) {
  EXPECT_NE(text.find(needle), std::string::npos) << "'" << text << "' lacks '" << needle << "'";
}

// One registration serves the flag, the config key, "a flag given beats the file", the
// unknown-key error and the run manifest's request.
TEST(OptionSet, OneRegistrationServesFlagKeyRequestAndErrors) {
  using O = train::Stage2Options;
  auto make = [] {
    auto s = std::make_unique<train::OptionSet<O>>();
    s->Add("margin", &O::margin, "triplet margin");
    s->Add("oversample", &O::oversample).NotRecorded();  // a config key only
    s->AddEnum("precision", &train::TrainOptions::precision,
               std::vector<std::pair<std::string, Precision>>{{"fp32", Precision::kFloat32},
                                                              {"bf16", Precision::kBFloat16}},
               "forwards");
    s->AddSwitchOff("cache_tokens", &O::cache_tokens, "recompute")
        .Alias("--no-cache")
        .NotRecorded();
    return s;
  };
  const std::string config =
      Config(R"({"margin": 0.1, "oversample": 3, "precision": "bf16", "cache_tokens": true})");
  {
    auto s = make();
    CLI::App app;
    s->AddFlags(&app);
    app.parse("--margin 0.5 --no-cache", false);
    O o;
    s->Resolve(config, o);
    EXPECT_EQ(o.margin, 0.5);  // the flag beats the file
    EXPECT_EQ(o.oversample, 3);
    EXPECT_EQ(o.precision, Precision::kBFloat16);
    EXPECT_FALSE(o.cache_tokens);  // --no-cache beats "cache_tokens": true
    EXPECT_EQ(s->Request(o), (nlohmann::json{{"margin", 0.5}, {"precision", "bf16"}}));
    EXPECT_EQ(s->Keys(),
              (std::set<std::string>{"cache_tokens", "margin", "oversample", "precision"}));
  }
  {
    auto s = make();
    CLI::App app;
    s->AddFlags(&app);
    app.parse("", false);
    O o;
    s->Resolve("", o);  // no file, no flag: the struct's defaults
    EXPECT_EQ(o.margin, 0.3);
    EXPECT_EQ(o.precision, Precision::kFloat32);
    EXPECT_TRUE(o.cache_tokens);
    ExpectHas(test::ErrorOf([&] { s->Resolve(Config(R"({"margn": 1})"), o); }),
              "unknown option 'margn': this command does not read it (it reads: cache_tokens, "
              "margin, oversample, precision)");
    ExpectHas(test::ErrorOf([&] { s->Resolve(Config(R"({"precision": "fp16"})"), o); }),
              "\"precision\" must be one of fp32, bf16, got \"fp16\"");
    ExpectHas(test::ErrorOf([&] { s->Resolve(Config(R"({"oversample": 2.5})"), o); }),
              "\"oversample\" must be a whole number, got 2.5");
  }
  {
    auto s = make();
    CLI::App app;
    s->AddFlags(&app);
    EXPECT_THROW(app.parse("--precision fp16", false), CLI::ValidationError);
  }
  {
    // A refused option: no config key, its flag fails, its fixed value still recorded.
    auto s = make();
    s->AddEnum("freeze", &O::freeze, &train::FreezePolicy::kind, train::FreezeKindChoices(),
               "policy")
        .Refuse("freeze", "nothing to freeze here");
    CLI::App app;
    s->AddFlags(&app);
    EXPECT_EQ(s->Keys().count("freeze"), 0u);
    O o;
    EXPECT_EQ(s->Request(o).at("freeze"), "paper");
    ExpectHas(test::ErrorOf([&] { s->Resolve(Config(R"({"freeze": "all"})"), o); }),
              "unknown option 'freeze'");
    app.parse("--freeze all", false);
    ExpectHas(test::ErrorOf([&] { s->Resolve("", o); }),
              "--freeze does not apply: nothing to freeze here");
    ExpectHas(test::ErrorOf([&] { s->Add("margin", &O::margin); }),
              "option 'margin' registered twice");
  }
  {
    // One name: the flag is the dashed key (--no- for a switch-off); an earlier flag or key stays
    // accepted, a file naming one option twice is refused.
    auto s = make();
    s->Add("freeze_blocks", &O::freeze, &train::FreezePolicy::blocks, "blocks")
        .Alias("--blocks")
        .KeyAlias("blocks")
        .RecordAs("trainable_blocks");
    CLI::App app;
    s->AddFlags(&app);
    app.parse("--no-cache-tokens --blocks 3", false);
    O o;
    s->Resolve(Config(R"({"blocks": 5, "oversample": 2})"), o);
    EXPECT_FALSE(o.cache_tokens);
    EXPECT_EQ(o.freeze.blocks, 3);  // the flag (its earlier spelling) beats the earlier key
    EXPECT_EQ(s->Request(o).at("trainable_blocks"), 3);
    EXPECT_EQ(s->Keys().count("blocks"), 1u);
    CLI::App app2;
    auto s2 = make();
    s2->Add("freeze_blocks", &O::freeze, &train::FreezePolicy::blocks, "blocks").KeyAlias("blocks");
    s2->AddFlags(&app2);
    app2.parse("--freeze-blocks 4", false);
    O o2;
    s2->Resolve(Config(R"({"blocks": 5})"), o2);
    EXPECT_EQ(o2.freeze.blocks, 4);
    ExpectHas(
        test::ErrorOf([&] { s2->Resolve(Config(R"({"blocks": 1, "freeze_blocks": 2})"), o2); }),
        "\"freeze_blocks\" and \"blocks\" name the same option; give one");
  }
}

TEST(TrainCommands, DropoutOutsideItsRangeIsRefused) {
  ExpectRefused(Stage1({"--dropout", "1.5"}), "usage: --dropout");
  ExpectRefused(Stage1({"--dropout", "-0.1"}), "usage: --dropout");
  ExpectRefused(Stage1({"--dropout", "1"}),
                "--dropout (the aggregator dropout) must be in [0, 1), got 1");
  // nan passed CLI::Range; every float option now refuses it while parsing (issue 30)
  ExpectRefused(Stage1({"--dropout", "nan"}), "usage: --dropout: must be a finite number");
}

TEST(TrainCommands, ChoicesAreRefusedNamingThem) {
  ExpectRefused(Stage1({"--config", Config(R"({"precision": "fp16"})")}),
                "\"precision\" must be one of fp32, bf16, got \"fp16\"");
  ExpectRefused(Stage1({"--config", Config(R"({"freeze": "most"})")}),
                "\"freeze\" must be one of paper, last_blocks, all, got \"most\"");
  ExpectRefused(Stage1({"--freeze", "most"}), "usage: --freeze");
  ExpectRefused(Distill({"--config", Config(R"({"select_metric": "loss"})")}),
                "\"select_metric\" must be one of cosine, agreement, got \"loss\"");
  CLI::App app;
  GlobalOptions global;
  AddTrainCommands(app, global);
  const std::vector<std::string> args = Stage1({"--precision", "fp16"});
  EXPECT_THROW(app.parse(std::vector<std::string>(args.rbegin(), args.rend())),
               CLI::ValidationError);
}

}  // namespace
}  // namespace rim
