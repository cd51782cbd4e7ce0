// `rim` subcommands for the data steps: scene (alias world), render, render-merge, positives,
// queries (alias simulate-flight), import-queries, pairs, bench render.
#pragma once
#include <CLI/App.hpp>

#include "data/core/global_options.h"

namespace rim {
void AddDataCommands(CLI::App& app, const GlobalOptions& global);
}  // namespace rim
