// Subcommands of the networks folder:
//   rim encode --weights dino_salad.ckpt --images DIR --out FILE   global SALAD descriptors
#pragma once

#include <CLI/App.hpp>

#include "data/core/global_options.h"

namespace rim {
void AddNetsCommands(CLI::App& app, const GlobalOptions& global);
}  // namespace rim
