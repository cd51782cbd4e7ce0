// The options every executable's subcommands share. A folder exposes
//   void Add<Name>Commands(CLI::App& app, const rim::GlobalOptions& global);
// declared in its own commands.h and registered with rim_add_commands() in its CMakeLists.txt;
// apps/ generates the `rim` executable's registry from those registrations.
#pragma once

#include <string>

namespace rim {

// Options shared by every subcommand (parsed before the subcommand runs).
struct GlobalOptions {
  std::string device = "cpu";  // --device cpu|cuda|cuda:N
  int threads = 0;             // --threads (0: LibTorch default)
  bool quiet = false;          // --quiet: no progress bars
  bool verbose = false;        // --verbose: debug logging
};

}  // namespace rim
