// `rim-data`: the data subcommands of `rim` (scene, render, render-merge, positives, queries,
// import-queries, pairs, bench render) in a torch-free executable, for render farms without
// LibTorch. Same global flags and error handling as `rim` (data/core/run_main.h).
#include <CLI/CLI.hpp>

#include "data/core/run_main.h"
#include "data/commands.h"

int main(int argc, char** argv) {
  CLI::App app{"rim-data: reference databases and query sets for RIM"};
  rim::GlobalOptions global;
  rim::AddDataCommands(app, global);
  return rim::RunMain(app, global, argc, argv);
}
