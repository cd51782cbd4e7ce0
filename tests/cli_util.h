// Running `rim` subcommands in-process for tests: the error message a command line gives.
#pragma once

#include <gtest/gtest.h>

#include <CLI/CLI.hpp>
#include <string>
#include <vector>

#include "data/core/global_options.h"
#include "data/core/check.h"

namespace rim::test {

// The rim::Error message of parsing (and running) `args` ("usage: " and CLI11's message when
// the command line itself is refused) with the commands `add` registers
// (e.g. AddTrainCommands), quiet; "" when it ran without one.
template <typename AddCommands>
std::string CommandError(AddCommands add, const std::vector<std::string>& args) {
  CLI::App app;
  GlobalOptions global;
  global.quiet = true;
  add(app, global);
  std::vector<std::string> rev(args.rbegin(), args.rend());
  try {
    app.parse(rev);
  } catch (const rim::Error& e) {
    return e.what();
  } catch (const CLI::ParseError& e) {  // a value the flag refuses (a choice, a range)
    return std::string("usage: ") + e.what();
  }
  return "";
}

// Expects the command line to fail with a message containing `needle`.
template <typename AddCommands>
void ExpectCommandRefused(AddCommands add, const std::vector<std::string>& args,
                          const std::string& needle) {
  std::string all;
  for (const auto& a : args) all += a + " ";
  const std::string e = CommandError(add, args);
  EXPECT_NE(e.find(needle), std::string::npos) << all << "-> '" << e << "'";
}

}  // namespace rim::test
