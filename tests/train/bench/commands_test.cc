// The one `rim bench` group (data/core/bench_group.h): every side's benchmarks are its
// subcommands, they run on tiny inputs (their timings are never checked), `rim bench`'s own flags
// are refused with them, and `rim bench distill` checks its output against its inputs.
#include <gtest/gtest.h>

#include <CLI/CLI.hpp>

#include <filesystem>
#include <fstream>
#include <set>
#include <string>

#include "data/commands.h"
#include "infer/bench/commands.h"
#include "tests/cli_util.h"
#include "tests/test_util.h"
#include "train/bench/commands.h"

namespace rim {
namespace {

namespace fs = std::filesystem;

#define EXPECT_HAS(text, words) \
  EXPECT_NE(std::string(text).find(words), std::string::npos) << "in: " << (text)

// As the `rim` executable registers them: data, then inference, then training.
void AddAllBenchmarks(CLI::App& app, const GlobalOptions& global) {
  AddDataCommands(app, global);
  AddBenchCommands(app, global);
  AddTrainBenchCommands(app, global);
}

TEST(BenchCommands, EveryBenchmarkIsASubcommandOfRimBench) {
  CLI::App app;
  GlobalOptions global;
  AddAllBenchmarks(app, global);
  std::set<std::string> names;
  for (const CLI::App* s : app.get_subcommand("bench")->get_subcommands({}))
    names.insert(s->get_name());
  EXPECT_EQ(names, (std::set<std::string>{"render", "match", "train", "distill"}));
  for (const CLI::App* s : app.get_subcommands({}))
    EXPECT_EQ(s->get_name().find("bench-"), std::string::npos) << s->get_name();
}

TEST(BenchCommands, MatchAndTrainRunOnTinyInputs) {
  EXPECT_EQ(test::CommandError(&AddAllBenchmarks,
                               {"bench", "match", "--keypoints", "64", "--repeats", "1"}),
            "");
  EXPECT_EQ(test::CommandError(&AddAllBenchmarks, {"bench", "train", "--model", "tiny", "--batch",
                                                   "8", "--size", "56", "--runs", "1"}),
            "");
}

TEST(BenchCommands, TheGroupsOwnFlagsAreRefusedWithASubcommand) {
  EXPECT_HAS(test::CommandError(&AddAllBenchmarks, {"bench", "--rim", "match"}),
             "rim bench match: --rim is an option of `rim bench` itself");
  EXPECT_HAS(test::CommandError(&AddAllBenchmarks, {"bench", "--runs", "3", "train"}),
             "rim bench train: --runs is an option of `rim bench` itself");
  EXPECT_HAS(test::CommandError(&AddAllBenchmarks, {"bench", "match", "--keypoints", "1"}),
             "rim bench match: --keypoints");
}

TEST(BenchCommands, DistillNeedsADatabaseAndNeverWritesOverIt) {
  EXPECT_HAS(test::CommandError(&AddAllBenchmarks, {"bench", "distill"}), "--db");
  const std::string dir = test::MakeTempDir("bench-distill");
  std::ofstream(dir + "/views.csv") << "id\n";
  EXPECT_HAS(test::CommandError(&AddAllBenchmarks,
                                {"bench", "distill", "--db", dir, "--out", dir + "/views.csv"}),
             "rim bench distill: the output '" + dir + "/views.csv'");
  fs::remove_all(dir);
}

}  // namespace
}  // namespace rim
