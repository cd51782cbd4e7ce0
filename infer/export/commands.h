// Subcommands of the export folder:
//   rim export --out rim.pt [--model rim.safetensors | --retriever R --student S --detector D]
//       writes the frozen TorchScript archive of the RIM model (exported_rim.h), optionally the
//       assembled one-file RimModel checkpoint (--save-model), and checks the archive against
//       the C++ modules (max abs error printed).
#pragma once

#include <CLI/App.hpp>

#include "data/core/global_options.h"

namespace rim {
void AddExportCommands(CLI::App& app, const GlobalOptions& global);
}  // namespace rim
