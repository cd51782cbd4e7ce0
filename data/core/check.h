// Error handling shared by every module: checks that throw with context.
//
//   RIM_CHECK(n > 0) << "batch size must be positive, got " << n;
//
// throws rim::Error("<file>:<line>: check failed: n > 0: batch size must be positive, got 0").
// Input errors are exceptions (never assert); the CLI turns them into a one-line message and a
// non-zero exit code.
#pragma once

#include <sstream>
#include <stdexcept>
#include <string>

namespace rim {

// The project's exception type: a message that names the thing and the problem.
class Error : public std::runtime_error {
 public:
  explicit Error(const std::string& what) : std::runtime_error(what) {}
};

namespace internal {

// Collects a message with operator<< and throws rim::Error when it goes out of scope.
class CheckFailure {
 public:
  CheckFailure(const char* file, int line, const char* condition);
  CheckFailure(const CheckFailure&) = delete;
  CheckFailure& operator=(const CheckFailure&) = delete;
  [[noreturn]] ~CheckFailure() noexcept(false);

  template <typename T>
  CheckFailure& operator<<(const T& value) {
    stream_ << value;
    return *this;
  }

 private:
  std::ostringstream stream_;
};

}  // namespace internal
}  // namespace rim

#define RIM_CHECK(condition) \
  if (condition) {           \
  } else                     \
    ::rim::internal::CheckFailure(__FILE__, __LINE__, #condition)

// Unconditional failure with a message: RIM_FAIL() << "unknown model " << name;
#define RIM_FAIL() ::rim::internal::CheckFailure(__FILE__, __LINE__, nullptr)
