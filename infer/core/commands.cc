#include "infer/core/commands.h"

#include <CLI/CLI.hpp>

#include <iostream>

#include "infer/core/device.h"

namespace rim {

void AddCoreCommands(CLI::App& app, const GlobalOptions& global) {
  auto* env = app.add_subcommand("env", "print LibTorch, CUDA, BLAS and allocator in use");
  env->callback([&global] {
    ParseDevice(global.device);
    std::cout << RuntimeSummary() << "\n";
  });
}

}  // namespace rim
