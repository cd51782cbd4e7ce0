// The one `main` path of every executable (`rim`, `rim-data`): the global flags, the logging
// level, parsing, and how a failure reaches the user (a usage error prints CLI11's message and
// help hint; any other error one "error: ..." line on stderr, exit status 1).
#pragma once

#include <CLI/CLI.hpp>
#include <spdlog/spdlog.h>

#include <cstdio>
#include <exception>
#include <functional>
#include <new>
#include <string>

#include "data/core/global_options.h"
#include "data/core/cli_checks.h"

namespace rim {

// Adds --threads, -q/--quiet and -v/--verbose to `app` (the subcommands read them from `global`),
// parses, and runs the chosen subcommand. `configure` runs once the command line is parsed and
// before the subcommand does (rim sets LibTorch's threads there). Returns the exit status.
inline int RunMain(CLI::App& app, GlobalOptions& global, int argc, char** argv,
                   const std::function<void()>& configure = {}) {
  app.require_subcommand(1);
  app.add_option("--threads", global.threads, "threads (0: all cores / LibTorch default)")
      ->check(CLI::Range(0, 4096));  // --threads -5 is refused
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
  } catch (const std::bad_alloc&) {
    std::fflush(stdout);
    std::fprintf(stderr,
                 "error: out of memory (is a --batch, --size or count too large for this "
                 "machine?)\n");
    return 1;
  } catch (const std::exception& e) {
    // On stderr (spdlog's default logger writes to stdout, where the error was lost among the
    // results a script captures), after what the command printed before it failed. LibTorch's
    // allocator failure ("DefaultCPUAllocator: can't allocate memory: ...") gets a human prefix.
    const std::string what = e.what();
    const bool memory = what.find("can't allocate memory") != std::string::npos;
    std::fflush(stdout);
    std::fprintf(stderr, "error: %s%s\n",
                 memory ? "out of memory (is a --batch, --size or count too large for this "
                          "machine?): "
                        : "",
                 what.c_str());
    std::fflush(stderr);
    return 1;
  }
  return 0;
}

}  // namespace rim
