// Subcommands of the matching folder:
//   rim match --image-a A --image-b B --out DIR --local dedode-b|dedode-g|rim [--weights W]
//       local features of two images, matched; matches.csv/json and a side-by-side matches.png.
#pragma once

#include <CLI/App.hpp>

#include "data/core/global_options.h"

namespace rim {
void AddMatchCommands(CLI::App& app, const GlobalOptions& global);
}  // namespace rim
