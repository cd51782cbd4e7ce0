#include "infer/bench/commands.h"

#include <CLI/CLI.hpp>

#include <iostream>
#include <memory>

#include "infer/bench/bench.h"
#include "infer/bench/rim_bench.h"

namespace rim {

void AddBenchCommands(CLI::App& app, const GlobalOptions& global) {
  auto opts = std::make_shared<bench::BenchOptions>();
  auto* cmd = app.add_subcommand(
      "bench", "time the SALAD retriever (ViT-B/14 + SALAD, random weights) and report memory");
  cmd->add_option("--model", opts->model, "preset: paper (ViT-B/14 + SALAD), tiny, vitl14, ...")
      ->capture_default_str();
  cmd->add_option("--size", opts->size, "square input side (multiple of 14)")->capture_default_str();
  cmd->add_option("--batches", opts->batches, "batch sizes")->capture_default_str();
  cmd->add_option("--warmup", opts->warmup, "untimed passes per batch size")->capture_default_str();
  cmd->add_option("--runs", opts->runs, "timed passes per batch size (median)")->capture_default_str();
  cmd->add_option("--aggregation-batch", opts->aggregation_batch,
                  "batch of the aggregation comparison")->capture_default_str();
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
  cmd->callback([opts, rim, rim_on, &global] {
    opts->device = global.device;
    if (*rim_on) {
      rim->device = global.device;
      rim->warmup = opts->warmup;
      rim->runs = opts->runs;
      std::cout << bench::FormatRimBenchReport(bench::RunRimBench(*rim)) << std::flush;
      return;
    }
    std::cout << bench::FormatReport(bench::RunBench(*opts)) << std::flush;
  });
}

}  // namespace rim
