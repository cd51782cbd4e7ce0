#pragma once
#include <CLI/App.hpp>

#include "data/core/global_options.h"

namespace rim {
// `rim index` (cached database features), `rim localize` (poses per query, JSON lines) and
// `rim eval` (paper metrics, latency per K, Markdown + JSON + PNG report).
void AddLocalizeCommands(CLI::App& app, const GlobalOptions& global);
}  // namespace rim
