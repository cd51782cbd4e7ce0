#pragma once
#include <CLI/App.hpp>

#include "apps/commands.h"

namespace rim {
// `rim env`: LibTorch, CUDA, BLAS and allocator in use.
void AddCoreCommands(CLI::App& app, const GlobalOptions& global);
}  // namespace rim
