// `rim mine`: one-shot hard-negative mining with the Stage-1 model (hard_negatives.h), its
// triplet file and summary.
#pragma once
#include <CLI/App.hpp>

#include "data/core/global_options.h"

namespace rim {
void AddMiningCommands(CLI::App& app, const GlobalOptions& global);
}  // namespace rim
