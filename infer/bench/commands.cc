#include "infer/bench/commands.h"

#include <CLI/CLI.hpp>

#include <algorithm>
#include <iostream>
#include <memory>

#include "data/core/bench_group.h"
#include "data/core/check.h"
#include "infer/bench/bench.h"
#include "infer/bench/confidence_bench.h"
#include "infer/bench/match_bench.h"
#include "infer/bench/profile.h"
#include "infer/bench/query_bench.h"
#include "infer/bench/rim_bench.h"
#include "infer/core/cli.h"
#include "infer/core/device.h"

namespace rim {

namespace {

// ---- rim bench match ----
void AddMatchBenchCommand(CLI::App* bench) {
  auto* c = bench->add_subcommand(
      "match",
      "the local branch on random inputs (CPU, --threads): dual-softmax matcher (fused vs the "
      "reference formulation, identical matches checked), mutual NN, and with --nets the DeDoDe "
      "detector L / descriptor B / VGG19-BN stream / RIM student decoder");
  auto o = std::make_shared<bench::MatchBenchOptions>();
  c->add_option("--size", o->size, "--nets: square image side (multiple of 14)")
      ->capture_default_str();
  c->add_option("--keypoints", o->keypoints, "keypoints on each side")->capture_default_str();
  c->add_option("--repeats", o->repeats, "timed runs after one warm-up (median)")
      ->capture_default_str();
  c->add_flag("--nets", o->nets, "also time the networks");
  c->callback([c, o] {
    RefuseBenchGroupOptions(*c);
    bench::RunMatchBench(*o);
  });
}

}  // namespace

void AddBenchCommands(CLI::App& app, const GlobalOptions& global) {
  auto opts = std::make_shared<bench::BenchOptions>();
  // The bench group (data/core/bench_group.h): alone, `rim bench` runs the benchmarks below; the
  // others are its subcommands (render, match, train, distill).
  auto* cmd = BenchGroup(app);
  cmd->description("time the SALAD retriever (ViT-B/14 + SALAD, random weights) and report memory");
  cmd->require_subcommand(0, 1);
  cmd->add_option("--model", opts->model,
                  "preset: paper (ViT-B/14 + SALAD), tiny, vitl14, ...; --query: paper | tiny")
      ->capture_default_str();
  cmd->add_option("--size", opts->size, "square input side (multiple of 14)")
      ->capture_default_str();
  cmd->add_option("--batches", opts->batches, "batch sizes")->capture_default_str();
  AddPrecisionFlag(cmd, opts->precision, "fp32 or bf16 (autocast)");
  cmd->add_option(
         "--warmup", opts->warmup,
         "untimed passes per batch size (--query: untimed queries, default 3 as the paper)")
      ->capture_default_str();
  cmd->add_option("--runs", opts->runs, "timed passes per batch size (median)")
      ->capture_default_str();
  cmd->add_option("--aggregation-batch", opts->aggregation_batch,
                  "batch of the aggregation comparison")
      ->capture_default_str();
  cmd->add_flag("--aggregation,!--no-aggregation", opts->compare_aggregation,
                "compare matmul vs materialising SALAD aggregation (default on)");
  // --rim: the RIM model and its parts (rim_bench.h) instead of the retriever alone.
  auto rim = std::make_shared<bench::RimBenchOptions>();
  auto rim_on = std::make_shared<bool>(false);
  cmd->add_flag("--rim", *rim_on,
                "time the RIM model and its parts (detector, VGG stream, student decoder, "
                "DeDoDe-G, matcher) vs SALAD + separate DeDoDe-G, at --sizes, batch 1");
  cmd->add_option("--sizes", rim->sizes, "--rim: square input sides")->capture_default_str();
  cmd->add_option("--keypoints", rim->num_keypoints, "--rim: keypoints (detector, matcher)")
      ->capture_default_str();
  cmd->add_flag("--fold-bn", rim->fold_batch_norm, "--rim: fold the VGG BatchNorms into convs");
  cmd->add_flag("--teacher,!--no-teacher", rim->teacher,
                "--rim: include DeDoDe-G and the separate pipeline (ViT-L)")
      ->capture_default_str();
  // --query: the paper's per-query latency protocol (query_bench.h).
  auto query = std::make_shared<bench::QueryBenchOptions>();
  auto query_on = std::make_shared<bool>(false);
  cmd->add_flag("--query", *query_on,
                "the paper's latency protocol: one query at a time, RIM path vs separate (SALAD + "
                "DeDoDe-G), Top-K over a synthetic 17,400-view index, matching, USAC-MAGSAC, PnP");
  cmd->add_option("--k", query->ks, "--query: candidates re-ranked")->capture_default_str();
  cmd->add_option("--views", query->views, "--query: database views")->capture_default_str();
  cmd->add_option("--queries", query->queries,
                  "--query: timed queries per path (stage medians; the paper protocol's mean; the "
                  "paper: 100)")
      ->capture_default_str();
  cmd->add_flag("--separate,!--no-separate", query->separate,
                "--query: also time the separate path")
      ->capture_default_str();
  // --confidence: what the per-pose confidence costs a query (confidence_bench.h).
  auto confidence_on = std::make_shared<bool>(false);
  cmd->add_flag("--confidence", *confidence_on,
                "the per-pose confidence's cost a query (inlier bounding box, "
                "ExtractConfidenceFeatures, Calibration::Probability) on synthetic results; "
                "--queries per run (default 10000), --runs, --warmup, --views");
  // --profile: where the RIM encode's time goes, beside the machine's GEMM figures (profile.h).
  auto profile_on = std::make_shared<bool>(false);
  cmd->add_flag("--profile", *profile_on,
                "profile the RimModel forward (--model paper | tiny, --size, --keypoints, "
                "--precision; --runs profiled passes after --warmup): time, GFLOP and GFLOP/s per "
                "stage and operator, beside this machine's fp32/bf16 GEMM and conv throughput");
  cmd->callback([cmd, opts, rim, rim_on, query, query_on, confidence_on, profile_on, &global] {
    if (!cmd->get_subcommands().empty()) return;  // a subcommand ran its benchmark
    opts->device = ParseDevice(global.device);
    // Each mode reads its own flags; a flag of another mode is refused rather than ignored.
    const bool conf = *confidence_on, profile = *profile_on;
    const std::string mode = profile     ? "--profile"
                             : conf      ? "--confidence"
                             : *query_on ? "--query"
                             : *rim_on   ? "--rim"
                                         : "the SALAD bench (no --rim / --query / --confidence)";
    auto refuse = [&](std::initializer_list<const char*> flags, bool applies, const char* where) {
      for (const char* f : flags)
        RIM_CHECK(applies || cmd->count(f) == 0)
            << "rim bench: " << f << " applies to " << where << ", not to " << mode;
    };
    RIM_CHECK(int(*query_on) + int(*rim_on) + int(conf) + int(profile) <= 1)
        << "rim bench: --rim, --query, --confidence and --profile are separate benchmarks; run "
           "one at a time";
    const bool salad = !*query_on && !*rim_on && !conf && !profile;
    refuse({"--batches", "--aggregation-batch", "--aggregation", "--no-aggregation"}, salad,
           "the SALAD bench");
    refuse({"--model"}, !*rim_on && !conf, "the SALAD bench, --query and --profile");
    refuse({"--size", "--precision"}, !conf, "the network benchmarks");
    refuse({"--runs"}, !*query_on, "the SALAD bench, --rim, --confidence and --profile");
    refuse({"--sizes", "--fold-bn", "--teacher", "--no-teacher"}, *rim_on, "--rim");
    refuse({"--keypoints"}, *rim_on || *query_on || profile, "--rim, --query and --profile");
    if (profile) {
      bench::ProfileOptions po;
      po.device = opts->device;
      po.precision = opts->precision;
      if (cmd->count("--model")) po.preset = opts->model;
      if (cmd->count("--size")) po.size = opts->size;
      if (cmd->count("--keypoints")) po.num_keypoints = rim->num_keypoints;
      if (cmd->count("--runs")) po.runs = opts->runs;
      if (cmd->count("--warmup")) po.warmup = opts->warmup;
      std::cout << bench::FormatProfileReport(bench::RunProfile(po)) << std::flush;
      return;
    }
    refuse({"--k", "--separate", "--no-separate"}, *query_on, "--query");
    refuse({"--views", "--queries"}, *query_on || conf, "--query and --confidence");
    if (conf) {
      bench::ConfidenceBenchOptions co;
      if (cmd->count("--queries")) co.queries = query->queries;
      if (cmd->count("--runs")) co.runs = opts->runs;
      if (cmd->count("--warmup")) co.warmup = opts->warmup;
      if (cmd->count("--views")) co.views = query->views;
      std::cout << bench::FormatConfidenceBenchReport(bench::RunConfidenceBench(co)) << std::flush;
      return;
    }
    if (*query_on) {
      query->device = opts->device;
      query->precision = opts->precision;
      query->size = opts->size;
      query->num_keypoints = rim->num_keypoints;
      if (cmd->count("--warmup")) query->warmup = opts->warmup;
      if (cmd->count("--model")) query->preset = opts->model;
      std::cout << bench::FormatQueryBenchReport(bench::RunQueryBench(*query)) << std::flush;
      return;
    }
    if (*rim_on) {
      rim->device = opts->device;
      rim->precision = opts->precision;
      rim->warmup = opts->warmup;
      rim->runs = opts->runs;
      std::cout << bench::FormatRimBenchReport(bench::RunRimBench(*rim)) << std::flush;
      return;
    }
    std::cout << bench::FormatReport(bench::RunBench(*opts)) << std::flush;
  });
  AddMatchBenchCommand(cmd);
}

}  // namespace rim
