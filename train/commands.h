#pragma once
#include <CLI/App.hpp>

#include "apps/commands.h"

namespace rim {
// `rim train stage1`, `rim mine`, `rim train stage2`.
void AddTrainCommands(CLI::App& app, const GlobalOptions& global);
}  // namespace rim
