#pragma once
#include <CLI/App.hpp>

#include "data/core/global_options.h"

namespace rim {
// `rim info CHECKPOINT`: format, tensors (dtype, shape), parameter counts in total and per
// top-level module, and the known model the keys match (.pth/.pt/.ckpt/.bin/.safetensors).
void AddWeightsCommands(CLI::App& app, const GlobalOptions& global);
}  // namespace rim
