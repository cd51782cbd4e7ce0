// `rim export` through the real CLI: a part that would silently be random is refused unless
// --preset asks for random weights, and --size does not silently override --height/--width.
#include "infer/export/commands.h"

#include <gtest/gtest.h>

#include <CLI/CLI.hpp>

#include <string>
#include <vector>

#include "data/core/check.h"
#include "tests/cli_util.h"

namespace rim {
namespace {

std::string ErrorOf(const std::vector<std::string>& args) { return test::CommandError(&AddExportCommands, args); }

TEST(ExportCommand, MissingPartsAreRefusedUnlessRandomIsAskedFor) {
  std::string e = ErrorOf({"export", "--out", "/nonexistent/rim.pt"});
  EXPECT_NE(e.find("(no --retriever)"), std::string::npos) << e;
  e = ErrorOf({"export", "--out", "/nonexistent/rim.pt", "--retriever", "r.safetensors", "--detector", "d.pth"});
  EXPECT_NE(e.find("(no --student)"), std::string::npos) << e;
  EXPECT_NE(e.find("--preset paper|tiny"), std::string::npos) << e;
  e = ErrorOf({"export", "--out", "/nonexistent/rim.pt", "--size", "112", "--height", "224"});
  EXPECT_NE(e.find("--size sets both sides"), std::string::npos) << e;
}

}  // namespace
}  // namespace rim
