#pragma once
#include <CLI/App.hpp>

#include "data/core/global_options.h"

namespace rim {
// `rim env`: LibTorch, CUDA, BLAS and allocator in use.
void AddCoreCommands(CLI::App& app, const GlobalOptions& global);
}  // namespace rim
