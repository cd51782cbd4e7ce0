#pragma once
#include <CLI/App.hpp>

#include "data/core/global_options.h"

namespace rim {
// `rim train stage1|stage2|pretrain|distill` (`rim mine` is mining/commands.h; `rim bench
// train` train/bench).
void AddTrainCommands(CLI::App& app, const GlobalOptions& global);
}  // namespace rim
