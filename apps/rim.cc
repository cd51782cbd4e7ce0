// rim — the command-line entry point. Each subcommand lives with the module that implements it.
#include <CLI/CLI.hpp>
#include <spdlog/spdlog.h>

#include <exception>

#include "apps/commands.h"
#include "data/core/check.h"
#include "infer/core/device.h"
#include "infer/core/commands.h"
#ifdef RIM_HAS_WEIGHTS
#include "infer/weights/commands.h"
#endif
#ifdef RIM_HAS_NETS
#include "infer/nets/commands.h"
#endif
#ifdef RIM_HAS_BENCH
#include "infer/bench/commands.h"
#endif

int main(int argc, char** argv) {
  CLI::App app{"rim — Retrieval-In-Matching: UAV localization training, distillation and export"};
  app.require_subcommand(1);
  rim::GlobalOptions global;
  app.add_option("--device", global.device, "cpu, cuda or cuda:N")->capture_default_str();
  app.add_option("--threads", global.threads, "intra-op threads (0 = LibTorch default)");
  app.add_flag("-q,--quiet", global.quiet, "no progress bars");
  app.add_flag("-v,--verbose", global.verbose, "debug logging");
  app.parse_complete_callback([&] {
    spdlog::set_level(global.verbose ? spdlog::level::debug : spdlog::level::info);
    rim::SetNumThreads(global.threads);
  });

  rim::AddCoreCommands(app, global);
#ifdef RIM_HAS_WEIGHTS
  rim::AddWeightsCommands(app, global);
#endif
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
