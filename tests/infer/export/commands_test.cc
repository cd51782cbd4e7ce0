// `rim export` through the real CLI: a part that would silently be random is refused unless
// --preset asks for random weights, and --size does not silently override --height/--width.
#include "infer/export/commands.h"

#include <gtest/gtest.h>

#include <CLI/CLI.hpp>

#include <filesystem>
#include <string>
#include <vector>

#include "data/core/check.h"
#include "tests/cli_util.h"
#include "tests/test_util.h"

namespace rim {
namespace {

std::string ErrorOf(const std::vector<std::string>& args) {
  return test::CommandError(&AddExportCommands, args);
}

TEST(ExportCommand, MissingPartsAreRefusedUnlessRandomIsAskedFor) {
  std::string e = ErrorOf({"export", "--out", "/nonexistent/rim.pt"});
  EXPECT_NE(e.find("(no --retriever)"), std::string::npos) << e;
  e = ErrorOf({"export", "--out", "/nonexistent/rim.pt", "--retriever", "r.safetensors",
               "--detector", "d.pth"});
  EXPECT_NE(e.find("(no --student)"), std::string::npos) << e;
  EXPECT_NE(e.find("--preset paper|tiny"), std::string::npos) << e;
  e = ErrorOf({"export", "--out", "/nonexistent/rim.pt", "--size", "112", "--height", "224"});
  EXPECT_NE(e.find("--size sets both sides"), std::string::npos) << e;
}

// --format, --half and --time-runs are refused by name where they do not apply.
TEST(ExportCommand, FormatHalfAndTimingAreChecked) {
  std::string e =
      ErrorOf({"export", "--out", "/nonexistent/rim.x", "--preset", "tiny", "--format", "tflite"});
  EXPECT_NE(e.find("unknown --format 'tflite'"), std::string::npos) << e;
  e = ErrorOf({"export", "--out", "/nonexistent/rim.pt", "--preset", "tiny", "--half"});
  EXPECT_NE(e.find("--half is supported for --format onnx only"), std::string::npos) << e;
  e = ErrorOf({"export", "--out", "/nonexistent/rim.onnx", "--preset", "tiny", "--format", "onnx",
               "--time-runs", "3"});
  EXPECT_NE(e.find("--time-runs times the TorchScript archive"), std::string::npos) << e;
}

#ifdef RIM_HAVE_ONNX
// `rim export --format onnx [--half]` writes a checked ONNX file.
TEST(ExportCommand, WritesOnnx) {
  const std::string dir = test::MakeTempDir("rim_export_onnx_cli");
  for (const bool half : {false, true}) {
    const std::string out = dir + (half ? "/half/rim.onnx" : "/rim.onnx");
    std::vector<std::string> args = {"export", "--out",           out, "--preset", "tiny", "--size",
                                     "56",     "--num-keypoints", "8", "--format", "onnx"};
    if (half) args.push_back("--half");
    EXPECT_EQ(ErrorOf(args), "");
    EXPECT_TRUE(std::filesystem::exists(out)) << out;
  }
  std::filesystem::remove_all(dir);
}
#endif

}  // namespace
}  // namespace rim
