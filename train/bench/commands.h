// `rim bench train` and `rim bench distill`: the training side's benchmarks, subcommands of the
// one `rim bench` group (data/core/bench_group.h).
#pragma once
#include <CLI/App.hpp>

#include "data/core/global_options.h"

namespace rim {
void AddTrainBenchCommands(CLI::App& app, const GlobalOptions& global);
}  // namespace rim
