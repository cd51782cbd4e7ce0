// The one `main` path of every executable (`rim`, `rim-data`): the global flags, the logging
// level, parsing, and how a failure reaches the user (a usage error prints CLI11's message and
// help hint; any other error one "error: ..." line on stderr, exit status 1).
#pragma once

#include <CLI/CLI.hpp>
#include <spdlog/spdlog.h>

#include <exception>
#include <functional>

#include "apps/commands.h"
#include "data/core/cli_checks.h"

namespace rim {

// Adds --threads, -q/--quiet and -v/--verbose to `app` (the subcommands read them from `global`),
// parses, and runs the chosen subcommand. `configure` runs once the command line is parsed and
// before the subcommand does (rim sets LibTorch's threads there). Returns the exit status.
inline int RunMain(CLI::App& app, GlobalOptions& global, int argc, char** argv,
                   const std::function<void()>& configure = {}) {
  app.require_subcommand(1);
  app.add_option("--threads", global.threads, "threads (0: all cores / LibTorch default)")
      ->check(CLI::Range(0, 4096));  // --threads -5 used to be accepted
  app.add_flag("-q,--quiet", global.quiet, "no progress bars");
  app.add_flag("-v,--verbose", global.verbose, "debug logging");
  RequireFiniteFloats(app);  // every command's float options, those of infer/localize included
  app.parse_complete_callback([&global, configure] {
    spdlog::set_level(global.verbose ? spdlog::level::debug : spdlog::level::info);
    if (configure) configure();
  });
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e);
  } catch (const std::exception& e) {
    spdlog::error("{}", e.what());
    return 1;
  }
  return 0;
}

}  // namespace rim
