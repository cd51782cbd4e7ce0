// `rim index`, `rim localize` and `rim eval` through the real CLI: options no selected backend
// reads, and backends whose weights would silently be random, are refused with an error naming
// the option, before any data is read (the paths below do not exist).
#include "infer/localize/commands.h"
#include "infer/localize/matching_commands.h"

#include <gtest/gtest.h>

#include <CLI/CLI.hpp>

#include <string>
#include <vector>

#include "data/core/check.h"
#include "tests/cli_util.h"

namespace rim {
namespace {

void ExpectRefused(const std::vector<std::string>& args, const std::string& needle) {
  test::ExpectCommandRefused(&AddLocalizeCommands, args, needle);
}

const std::vector<std::string> kLocalize = {
    "localize",       "--db",  "/nonexistent/db",       "--queries",
    "/nonexistent/q", "--out", "/nonexistent/out.jsonl"};
const std::vector<std::string> kEval = {
    "eval",           "--db",     "/nonexistent/db",    "--queries",
    "/nonexistent/q", "--report", "/nonexistent/report"};

std::vector<std::string> With(std::vector<std::string> base, const std::vector<std::string>& more) {
  base.insert(base.end(), more.begin(), more.end());
  return base;
}

TEST(LocalizeCommands, RimWithoutAModelIsRefused) {
  ExpectRefused(With(kLocalize, {"--backend", "rim"}), "--backend rim needs --rim-model");
  ExpectRefused({"index", "--db", "/nonexistent/db", "--backend", "rim"},
                "--backend rim needs --rim-model");
  ExpectRefused(With(kEval, {"--compare", "sift,rim"}), "--backend rim needs --rim-model");
  ExpectRefused(
      With(kLocalize, {"--backend", "rim", "--rim-model", "m.pt", "--rim-preset", "tiny"}),
      "--rim-model and --rim-preset exclude each other");
}

TEST(LocalizeCommands, SeparateWithoutWeightsIsRefused) {
  ExpectRefused(With(kLocalize, {"--backend", "separate", "--retriever-model", "tiny"}),
                "--backend separate needs --detector and --descriptor");
  ExpectRefused(With(kLocalize, {"--backend", "separate", "--detector", "d.pth"}),
                "--backend separate needs --detector and --descriptor");
}

TEST(LocalizeCommands, OptionsOfAnotherBackendAreRefused) {
  ExpectRefused(With(kLocalize, {"--backend", "rim", "--rim-model", "m.pt", "--sift-ratio", "0.7"}),
                "--sift-ratio applies to --backend sift only");
  ExpectRefused(With(kLocalize, {"--rim-model", "m.pt"}),
                "--rim-model applies to --backend rim only");
  ExpectRefused(With(kLocalize, {"--descriptor", "g.pth"}),
                "--descriptor applies to --backend separate only");
  ExpectRefused(
      With(kLocalize, {"--backend", "rim", "--rim-model", "m.pt", "--retriever", "r.ckpt"}),
      "--retriever applies to");
  ExpectRefused(With(kLocalize, {"--ann-ef", "64"}), "--ann-ef applies with --ann only");
  ExpectRefused(With(kLocalize, {"--refine-px", "1"}),
                "--refine-px applies to --backend separate|rim");
  ExpectRefused(With(kLocalize, {"--backend", "rim", "--rim-model", "m.pt", "--refine-px", "9"}),
                "--refine-px must be in [0, 8]");
  ExpectRefused({"index", "--db", "/nonexistent/db", "--backend", "rim", "--rim-model", "m.pt",
                 "--refine-px", "1"},
                "rim index: --refine-px moves query points at localization");
}

TEST(LocalizeCommands, EvalCompareIsChecked) {
  ExpectRefused(With(kEval, {"--backend", "sift", "--compare", "sift,separate"}),
                "--backend and --compare exclude each other");
  ExpectRefused(With(kEval, {"--compare", "sift,orb"}),
                "--compare must be one of sift, separate, rim, got 'orb'");
  ExpectRefused(With(kEval, {"--compare", "sift,sift"}), "names sift twice");
  ExpectRefused(With(kEval, {"--compare", "sift,rim", "--rim-model", "m.pt", "--out", "x.jsonl"}),
                "--out names one file");
  ExpectRefused(With(kEval, {"--compare", "sift,rim", "--rim-model", "m.pt", "--index", "i"}),
                "--index names one index");
  ExpectRefused(With(kEval, {"--latency-k", "5,x"}), "--latency-k");
  ExpectRefused(With(kEval, {"--latency-k", "5,0"}), "positive integers");
}

// Choices are parsed at the command line into the option structs' enums; other values are
// refused there, naming the flag.
TEST(LocalizeCommands, ChoicesAreRefusedAtTheCommandLine) {
  ExpectRefused(With(kLocalize, {"--backend", "orb"}), "--backend");
  ExpectRefused(With(kLocalize, {"--precision", "fp16"}), "--precision");
  ExpectRefused(With(kEval, {"--compare", "sift,,rim"}),
                "rim eval: --compare must be one of sift, separate, rim, got ''");
}

TEST(LocalizeCommands, DefaultsAreThePapers) {
  CLI::App app;
  GlobalOptions global;
  AddLocalizeCommands(app, global);
  for (const char* cmd : {"localize", "eval"}) {
    CLI::App* c = app.get_subcommand(cmd);
    EXPECT_EQ(c->get_option("--k")->get_default_str(), "5") << cmd;
    EXPECT_EQ(c->get_option("--min-inliers")->get_default_str(), "0") << cmd;
    // The paper's 8 px on queries resized to 322 px, scaled to each query (5.57 px at 224 x 168).
    EXPECT_EQ(c->get_option("--verify-px")->get_default_str(), "8") << cmd;
    EXPECT_EQ(c->get_option("--threshold-side")->get_default_str(), "322") << cmd;
  }
  CLI::App* e = app.get_subcommand("eval");
  EXPECT_EQ(e->get_option("--warmup")->get_default_str(), "3");
  EXPECT_EQ(e->get_option("--latency-queries")->get_default_str(), "100");
}

// rim eval-matching adds the same backend group (the flags it uses) and the same checks.
TEST(LocalizeCommands, EvalMatchingSharesTheBackendGroupAndItsChecks) {
  auto refused = [](const std::vector<std::string>& more, const std::string& needle) {
    test::ExpectCommandRefused(
        &AddMatchingEvalCommands,
        With({"eval-matching", "--pairs", "/nonexistent/p.csv", "--report", "/nonexistent/r"},
             more),
        needle);
  };
  refused({"--compare", "rim"}, "rim eval-matching: --backend rim needs --rim-model");
  refused({"--compare", "sift,separate", "--detector", "d.pth"},
          "--backend separate needs --detector and --descriptor");
  refused({"--compare", "sift", "--detector", "d.pth"},
          "--detector applies to --backend separate (and rim with --rim-preset) only");
  refused({"--compare", "sift", "--size", "100"}, "--size must be a positive multiple of 14");
  // A preset it does not offer is not suggested.
  const std::string e = test::CommandError(
      &AddMatchingEvalCommands, {"eval-matching", "--pairs", "/nonexistent/p.csv", "--report",
                                 "/nonexistent/r", "--compare", "rim"});
  EXPECT_EQ(e.find("--rim-preset tiny|paper builds"), std::string::npos) << e;
}

// One --seed: a whole number from 0 to 2^64-1, not wrapped or truncated.
TEST(LocalizeCommands, SeedIsRangeChecked) {
  for (const char* seed : {"-1", "18446744073709551616", "1.5", "1e3"})
    ExpectRefused(
        With(kLocalize, {"--seed", seed}),
        std::string("a seed is a whole number from 0 to 18446744073709551615, got ") + seed);
}

}  // namespace
}  // namespace rim
