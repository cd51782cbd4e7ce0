// rim — the command-line entry point. Each subcommand lives with the module that implements it.
#include <CLI/CLI.hpp>
#include <spdlog/spdlog.h>

#include <exception>
#include <thread>

#include "apps/commands.h"
#include "data/core/check.h"
#include "infer/core/device.h"
#include "rim_commands_registry.h"

int main(int argc, char** argv) {
  CLI::App app{"rim — Retrieval-In-Matching: UAV localization training, distillation and export"};
  app.require_subcommand(1);
  rim::GlobalOptions global;
  app.add_option("--device", global.device, "cpu, cuda or cuda:N")->capture_default_str();
  app.add_option("--threads", global.threads, "intra-op threads (0 = LibTorch default)")
      ->check(CLI::Range(0, 4096));  // --threads -5 used to be accepted
  app.add_flag("-q,--quiet", global.quiet, "no progress bars");
  app.add_flag("-v,--verbose", global.verbose, "debug logging");
  app.parse_complete_callback([&] {
    spdlog::set_level(global.verbose ? spdlog::level::debug : spdlog::level::info);
    rim::SetNumThreads(global.threads > 0 ? global.threads
                                          : int(std::thread::hardware_concurrency()));
  });

  rim::AddAllCommands(app, global);
#ifdef RIM_HAS_NETS
  rim::AddNetsCommands(app, global);
#endif
#ifdef RIM_HAS_BENCH
  rim::AddBenchCommands(app, global);
#endif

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
