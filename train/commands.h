#pragma once
#include <CLI/App.hpp>

#include "data/core/global_options.h"

namespace rim {
// `rim train stage1|stage2|pretrain|distill|bench` (`rim mine` is mining/commands.h).
void AddTrainCommands(CLI::App& app, const GlobalOptions& global);
}  // namespace rim
