#pragma once
#include <CLI/App.hpp>

#include "data/core/global_options.h"

namespace rim {
// `rim eval-matching`: the matching benchmark (matching_eval.h) of several local-feature backends
// side by side on ground-truth pairs: report.json, report.md, precision.png, matches_<backend>.png.
void AddMatchingEvalCommands(CLI::App& app, const GlobalOptions& global);
}  // namespace rim
