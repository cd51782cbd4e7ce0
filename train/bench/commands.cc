#include "train/bench/commands.h"

#include <CLI/CLI.hpp>

#include <memory>
#include <string>
#include <vector>

#include "data/core/bench_group.h"
#include "data/core/check.h"
#include "data/core/cli_checks.h"
#include "data/core/paths.h"
#include "infer/core/cli.h"
#include "infer/core/device.h"
#include "train/bench/distill_bench.h"
#include "train/bench/stage1_bench.h"

namespace rim {
namespace {

// ---- rim bench train ----
void AddStage1BenchCommand(CLI::App* bench, const GlobalOptions& global) {
  auto* c = bench->add_subcommand("train",
                                  "time a Stage-1 step with cached vs recomputed backbone tokens");
  struct Args {
    std::string preset = "paper", trace;
    int batch = 32, size = 322, runs = 5;
    Precision precision = Precision::kFloat32;
  };
  auto a = std::make_shared<Args>();
  c->add_option("--model", a->preset, "model preset")->capture_default_str();
  c->add_option("--batch", a->batch, "images per step")->capture_default_str();
  c->add_option("--size", a->size, "input side")->capture_default_str();
  c->add_option("--runs", a->runs, "timed cached steps (recomputed: runs / 5)")
      ->capture_default_str();
  c->add_option("--trace", a->trace, "write a Chrome trace of one cached step to this file");
  AddPrecisionFlag(c, a->precision, "fp32 or bf16 (autocast)");
  c->callback([c, a, &global] {
    RefuseBenchGroupOptions(*c);
    bench::BenchStage1(a->preset, a->batch, a->size, a->runs, ParseDevice(global.device), a->trace,
                       a->precision);
  });
}

// ---- rim bench distill ----
void AddDistillBenchCommand(CLI::App* bench, const GlobalOptions& global) {
  auto* c = bench->add_subcommand(
      "distill",
      "a distillation run on a database with a random-init teacher (the same TrainDistill as "
      "rim train distill): validation before / after, images/s, token-cache error, peak RSS");
  auto b = std::make_shared<bench::DistillBenchOptions>();
  c->add_option("--db", b->db, "training database folder")->required();
  c->add_option("--queries", b->queries, "queries.csv whose images join the training images");
  c->add_option("--val-queries", b->val_queries, "validation queries.csv (pairs against --db)");
  c->add_option("--out", b->out, "output folder (checkpoints; default: none)");
  c->add_option("--preset", b->preset, "student and teacher preset: tiny | paper")
      ->capture_default_str();
  c->add_option("--size", b->size, "input side")->capture_default_str();
  c->add_option("--epochs", b->epochs, "epochs")->capture_default_str();
  c->add_option("--lr", b->lr, "learning rate")->capture_default_str();
  c->add_option("--batch", b->batch, "images per step")->capture_default_str();
  c->add_option("--max-steps", b->max_steps, "stop after this many steps (0: all)")
      ->capture_default_str();
  c->add_option("--max-images", b->max_images, "train on the first N images (0: all)")
      ->capture_default_str();
  c->add_flag("--no-cache", b->no_cache, "recompute the frozen backbones every step");
  c->add_flag("--fp32-cache", b->fp32_cache, "float32 token caches (default float16)");
  c->callback([c, b] {
    RefuseBenchGroupOptions(*c);
    std::vector<std::string> trees;
    std::vector<std::string> inputs = DatabaseInputs(b->db, &trees);
    inputs.push_back(b->queries);
    inputs.push_back(b->val_queries);
    CheckOutputsAgainstInputs("rim bench distill", inputs, {b->out}, trees);
    bench::RunDistillBench(*b);
  });
}

}  // namespace

void AddTrainBenchCommands(CLI::App& app, const GlobalOptions& global) {
  CLI::App* bench = BenchGroup(app);
  AddStage1BenchCommand(bench, global);
  AddDistillBenchCommand(bench, global);
  RequireFiniteFloats(app);  // no inf or NaN in any float option (data/core/cli_checks.h)
}

}  // namespace rim
