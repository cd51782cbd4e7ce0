// The data commands through the real CLI: flags of the other kind of input are refused, not
// ignored.
#include "data/commands.h"

#include <gtest/gtest.h>

#include <CLI/CLI.hpp>

#include <string>
#include <vector>

#include "data/core/check.h"
#include "tests/cli_util.h"

namespace rim {
namespace {

std::string ErrorOf(const std::vector<std::string>& args) {
  return test::CommandError(&AddDataCommands, args);
}

TEST(DataCommands, ImportQueriesRefusesTheOtherFormatsFlags) {
  std::string e = ErrorOf({"import-queries", "--crossloc", "/nonexistent/c", "--out", "q.csv"});
  EXPECT_NE(e.find("--out applies to --dji and --photos only"), std::string::npos) << e;
  e = ErrorOf({"import-queries", "--crossloc", "/nonexistent/c", "--hfov", "70"});
  EXPECT_NE(e.find("--hfov applies to --dji and --photos only"), std::string::npos) << e;
  e = ErrorOf({"import-queries", "--dji", "/nonexistent/f.csv", "--vertical-offset", "3"});
  EXPECT_NE(e.find("--vertical-offset applies to --photos only"), std::string::npos) << e;
  e = ErrorOf({"import-queries", "--dji", "/nonexistent/f.csv", "--require-pose"});
  EXPECT_NE(e.find("--require-pose applies to --photos only"), std::string::npos) << e;
  e = ErrorOf({"import-queries", "--photos", "/nonexistent/p", "--width", "640"});
  EXPECT_NE(e.find("--width applies to --dji only"), std::string::npos) << e;
  e = ErrorOf({"import-queries", "--photos", "/nonexistent/p", "--alt-offset", "3"});
  EXPECT_NE(e.find("--alt-offset applies to --dji only"), std::string::npos) << e;
  e = ErrorOf({"import-queries", "--photos", "/nonexistent/p", "--dji", "/nonexistent/f.csv"});
  EXPECT_NE(e.find("exclude each other"), std::string::npos) << e;
  e = ErrorOf({"import-queries", "--photos", "/nonexistent/p"});
  EXPECT_NE(e.find("'/nonexistent/p' does not exist"), std::string::npos) << e;
  e = ErrorOf({"import-queries"});
  EXPECT_NE(e.find("pass --crossloc, --dji or --photos"), std::string::npos) << e;
  e = ErrorOf({"import-queries", "--dji", "/nonexistent/f.csv", "--origin", "1,2,3"});
  EXPECT_NE(e.find("--origin applies to --crossloc only"), std::string::npos) << e;
  e = ErrorOf({"import-queries", "--dji", "/nonexistent/f.csv", "--crossloc", "/nonexistent/c"});
  EXPECT_NE(e.find("exclude each other"), std::string::npos) << e;
  e = ErrorOf({"import-queries", "--dji", "/nonexistent/f.csv", "--focal", "500", "--hfov", "60"});
  EXPECT_NE(e.find("--focal and --hfov"), std::string::npos) << e;
}

TEST(DataCommands, MeshFlagsOfTheOtherKindAreRefused) {
  std::string e = ErrorOf(
      {"render", "--mesh", "synthetic:urban", "--georef", "g.json", "--out", "/nonexistent/db"});
  EXPECT_NE(e.find("--georef applies to a mesh file"), std::string::npos) << e;
  e = ErrorOf({"render", "--mesh", "/nonexistent/area.glb", "--world-size", "300", "--out",
               "/nonexistent/db"});
  EXPECT_NE(e.find("--world-size applies to --mesh synthetic"), std::string::npos) << e;
}

}  // namespace
}  // namespace rim
