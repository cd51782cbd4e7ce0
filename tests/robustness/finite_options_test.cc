// Issue 30, item 3: every float option is finite at its door. inf, nan and values beyond float
// range (1e308: inf in a float32 computation) are refused while parsing, naming the flag, for the
// commands of every group (data/core/cli_checks.h); finite values still parse.
#include <gtest/gtest.h>

#include <string>
#include <vector>

#include "data/commands.h"
#include "data/core/cli_checks.h"
#include "infer/match/commands.h"
#include "tests/cli_util.h"
#include "tests/test_util.h"
#include "train/commands.h"
#include "train/teacher_commands.h"

namespace rim {
namespace {

using test::CommandError;

#define EXPECT_HAS(text, words) \
  EXPECT_NE((text).find(words), std::string::npos) << "message: " << (text)

TEST(FiniteOptions, TheValidatorRefusesInfNanAndBeyondFloatRange) {
  const CLI::Validator v = FiniteNumber();
  for (std::string s : {"inf", "-inf", "nan", "NaN", "1e308", "-1e39", "1e400"})
    EXPECT_HAS(v(s), "must be a finite number") << s;
  for (std::string s : {"0", "-3.5", "1e38", "2.5e-300"}) EXPECT_EQ(v(s), "") << s;
}

TEST(FiniteOptions, DataCommandsRefuseThemWhileParsing) {
  const std::string dir = test::MakeTempDir("finite-data");
  for (const char* bad : {"inf", "nan", "1e308"}) {
    EXPECT_HAS(CommandError(AddDataCommands, {"render", "--out", dir + "/db", "--spacing", bad}),
               "--spacing: must be a finite number");
    EXPECT_HAS(CommandError(AddDataCommands, {"pairs", "--db", dir + "/db", "--out", dir + "/p.csv",
                                              "--min-overlap", bad}),
               "--min-overlap: must be a finite number");
  }
  // an option without a range of its own is checked too
  EXPECT_HAS(CommandError(AddDataCommands,
                          {"render", "--out", dir + "/db", "--roll", "-inf", "--hfov", "60"}),
             "--roll: must be a finite number");
}

TEST(FiniteOptions, TrainerAndMatchOptionsRefuseThemWhileParsing) {
  const std::string dir = test::MakeTempDir("finite-train");
  // --detector-weight inf used to be accepted and recorded as null in run.json
  EXPECT_HAS(CommandError(AddTeacherCommands, {"train", "teacher", "--pairs", dir + "/p.csv",
                                               "--out", dir + "/run", "--detector-weight", "inf"}),
             "--detector-weight: must be a finite number");
  EXPECT_HAS(
      CommandError(AddTrainCommands, {"train", "stage1", "--queries", dir + "/q.csv", "--positives",
                                      dir + "/pos", "--out", dir + "/run", "--lr", "nan"}),
      "--lr: must be a finite number");
  EXPECT_HAS(CommandError(AddMatchCommands, {"match", "--image-a", "a.png", "--image-b", "b.png",
                                             "--out", dir + "/m", "--threshold", "1e308"}),
             "--threshold: must be a finite number");
}

TEST(FiniteOptions, CheckedOnceWhenGroupsAndMainBothAddIt) {
  CLI::App app;
  GlobalOptions global;
  AddDataCommands(app, global);
  RequireFiniteFloats(app);  // as rim's main does after every group
  CLI::Option* spacing = app.get_subcommand("render")->get_option("--spacing");
  int finite = 0;
  for (int i = 0;; ++i) {
    try {
      finite += spacing->get_validator(i)->get_name() == kFiniteValidatorName;
    } catch (const CLI::OptionNotFound&) {
      break;
    }
  }
  EXPECT_EQ(finite, 1);
  std::vector<std::string> args = {"x", "--out", "1e308", "--spacing", "render"};  // reversed
  EXPECT_THROW(app.parse(args), CLI::ValidationError);
}

}  // namespace
}  // namespace rim
