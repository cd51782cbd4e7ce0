#include "tests/test_util.h"

#include <cstdlib>
#include <filesystem>
#include <random>

#include "data/core/check.h"

namespace rim::test {

std::string ReferenceDir() {
  if (const char* env = std::getenv("RIM_REFERENCE_DIR"); env && *env) return env;
  if (const char* env = std::getenv("RIM_REFERENCE_DIR_DEFAULT"); env && *env) return env;
  return RIM_SOURCE_DIR_STR "/../shared/reference";
}

std::string SourceDir() { return RIM_SOURCE_DIR_STR; }

std::string MakeTempDir(const std::string& tag) {
  namespace fs = std::filesystem;
  std::random_device rd;
  for (int attempt = 0; attempt < 100; ++attempt) {
    fs::path p = fs::temp_directory_path() / ("rim-" + tag + "-" + std::to_string(rd()));
    if (fs::create_directories(p)) return p.string();
  }
  return (fs::temp_directory_path() / ("rim-" + tag)).string();
}

std::string ErrorOf(const std::function<void()>& f) {
  try {
    f();
  } catch (const Error& e) {
    return e.what();
  } catch (const std::exception& e) {
    return std::string("NOT A rim::Error: ") + e.what();
  }
  return "";
}

}  // namespace rim::test
