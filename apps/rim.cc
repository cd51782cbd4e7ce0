// rim — the command-line entry point. Each subcommand lives with the module that implements it
// (rim_add_commands in its CMakeLists.txt); the generated registry adds them all.
#include <CLI/CLI.hpp>

#include <thread>

#include "data/core/run_main.h"
#include "infer/core/device.h"
#include "rim_commands_registry.h"

int main(int argc, char** argv) {
  CLI::App app{"rim — Retrieval-In-Matching: UAV localization training, distillation and export"};
  rim::GlobalOptions global;
  app.add_option("--device", global.device, "cpu, cuda or cuda:N")->capture_default_str();
  rim::AddAllCommands(app, global);
  return rim::RunMain(app, global, argc, argv, [&global] {
    rim::SetNumThreads(global.threads > 0 ? global.threads
                                          : int(std::thread::hardware_concurrency()));
  });
}
