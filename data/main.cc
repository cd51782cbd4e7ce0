// `rim-data`: the data subcommands of `rim` (scene, render, render-merge, positives, queries,
// import-queries, bench-render) in a torch-free executable, for render farms without LibTorch.
#include <CLI/CLI.hpp>
#include <spdlog/spdlog.h>

#include <exception>
#include <iostream>

#include "apps/commands.h"
#include "data/commands.h"

int main(int argc, char** argv) {
  CLI::App app{"rim-data: reference databases and query sets for RIM"};
  rim::GlobalOptions global;
  app.add_option("--threads", global.threads, "threads (0: all cores)");
  app.add_flag("--quiet", global.quiet, "no progress bars");
  app.add_flag("--verbose", global.verbose, "debug logging");
  app.require_subcommand(1);
  rim::AddDataCommands(app, global);
  app.parse_complete_callback([&] {
    if (global.verbose) spdlog::set_level(spdlog::level::debug);
  });
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e);
  } catch (const std::exception& e) {
    std::cerr << "error: " << e.what() << "\n";
    return 1;
  }
  return 0;
}
