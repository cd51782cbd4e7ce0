#include "infer/bench/commands.h"

#include <CLI/CLI.hpp>

#include <iostream>
#include <memory>

#include "infer/bench/bench.h"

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
  cmd->callback([opts, &global] {
    opts->device = global.device;
    std::cout << bench::FormatReport(bench::RunBench(*opts)) << std::flush;
  });
}

}  // namespace rim
