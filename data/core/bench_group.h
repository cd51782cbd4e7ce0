// `bench`: the one command group of every benchmark (docs/benchmarks.md). Each side adds its
// benchmarks to it as subcommands: `rim bench render` (data/commands.cc, also in rim-data),
// `rim bench match` (infer/bench), `rim bench train` and `rim bench distill` (train/bench);
// `rim bench` itself, with no subcommand, runs the inference benchmarks of infer/bench.
#pragma once

#include <CLI/CLI.hpp>

#include <string>

#include "data/core/check.h"

namespace rim {

// The `bench` subcommand of `app`, added by the first caller (a subcommand is then required;
// infer/bench, which gives `rim bench` a benchmark of its own, makes it optional).
inline CLI::App* BenchGroup(CLI::App& app) {
  for (CLI::App* sub : app.get_subcommands([](CLI::App* s) { return s->get_name() == "bench"; }))
    return sub;
  CLI::App* bench = app.add_subcommand("bench", "benchmarks (never timed tests)");
  bench->require_subcommand(1);
  return bench;
}

// Refuses the options of `rim bench` itself given with one of its subcommands (`rim bench --rim
// render`): they belong to the benchmark `rim bench` runs alone, and would be ignored.
inline void RefuseBenchGroupOptions(const CLI::App& sub) {
  const CLI::App* group = sub.get_parent();
  if (group == nullptr) return;
  for (const CLI::Option* o : group->get_options()) {
    RIM_CHECK(o->count() == 0) << "rim bench " << sub.get_name() << ": " << o->get_name()
                               << " is an option of `rim bench` itself, not of `rim bench "
                               << sub.get_name() << "`";
  }
}

}  // namespace rim
