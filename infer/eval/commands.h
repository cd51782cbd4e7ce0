// Subcommands of the evaluation folder:
//   rim eval-retrieval --db DB --queries QDIR --weights A --weights B ... --out FILE.json
//     retrieval Recall@K of several retrievers over the same queries with 95 % bootstrap
//     intervals, and the paired interval of each consecutive difference (the adaptation study's
//     Stage 1 - start and Stage 2 - Stage 1; eval::RecallComparison).
#pragma once

#include <CLI/App.hpp>

#include "data/core/global_options.h"

namespace rim {
void AddEvalCommands(CLI::App& app, const GlobalOptions& global);
}  // namespace rim
