// `rim bench`: ViT-B/14 + SALAD at 322x322 with random weights (see bench.h).
#pragma once

#include <CLI/App.hpp>

#include "data/core/global_options.h"

namespace rim {
void AddBenchCommands(CLI::App& app, const GlobalOptions& global);
}  // namespace rim
