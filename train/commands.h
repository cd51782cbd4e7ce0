#pragma once
#include <CLI/App.hpp>

#include "data/core/global_options.h"

namespace rim {
// `rim train stage1`, `rim mine`, `rim train stage2`.
void AddTrainCommands(CLI::App& app, const GlobalOptions& global);
}  // namespace rim
