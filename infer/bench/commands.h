// `rim bench`: ViT-B/14 + SALAD at 322x322 with random weights (bench.h), --rim, --query,
// --confidence, --profile; and `rim bench match`. The other benchmarks join the same group
// (data/core/bench_group.h).
#pragma once

#include <CLI/App.hpp>

#include "data/core/global_options.h"

namespace rim {
void AddBenchCommands(CLI::App& app, const GlobalOptions& global);
}  // namespace rim
