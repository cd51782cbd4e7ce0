#include "data/core/check.h"

#include <cstring>

namespace rim::internal {

CheckFailure::CheckFailure(const char* file, int line, const char* condition) {
  const char* base = std::strrchr(file, '/');
  stream_ << (base ? base + 1 : file) << ":" << line << ": ";
  if (condition) stream_ << "check failed: " << condition << ": ";
}

CheckFailure::CheckFailure(const char* file, int line, const char* condition,
                           const std::string& values)
    : CheckFailure(file, line, nullptr) {
  stream_ << "check failed: " << condition << " (" << values << "): ";
}

CheckFailure::~CheckFailure() noexcept(false) { throw Error(stream_.str()); }

}  // namespace rim::internal
