// Error handling shared by every module: checks that throw with context.
//
//   RIM_CHECK(n > 0) << "batch size must be positive, got " << n;
//
// throws rim::Error("<file>:<line>: check failed: n > 0: batch size must be positive, got 0").
// Comparisons print both values (as COLMAP's THROW_CHECK_OP):
//
//   RIM_CHECK_GT(n, 0) << "batch size must be positive";
//
// throws rim::Error("<file>:<line>: check failed: n > 0 (0 vs 0): batch size must be positive").
// RIM_CHECK_EQ / NE / LT / LE / GT / GE evaluate each operand once; integers of mixed signedness
// compare by value (-1 < 0u holds), floating-point comparisons with NaN fail.
// Input errors are exceptions (never assert); the CLI turns them into a one-line message and a
// non-zero exit code.
#pragma once

#include <cstdint>
#include <sstream>
#include <stdexcept>
#include <string>
#include <type_traits>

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
  // A failed comparison: "check failed: <condition> (<values>): ".
  CheckFailure(const char* file, int line, const char* condition, const std::string& values);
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

// The outcome of a comparison check: ok, or the two values as "a vs b".
struct CheckOpResult {
  bool ok = true;
  std::string values;
};

template <typename T>
void PrintCheckValue(std::ostream& os, const T& v) {
  if constexpr (std::is_same_v<T, char> || std::is_same_v<T, signed char> ||
                std::is_same_v<T, unsigned char>) {
    os << static_cast<int>(v);
  } else if constexpr (std::is_same_v<T, bool>) {
    os << (v ? "true" : "false");
  } else {
    os << v;
  }
}

// a OP b, by value for integers of mixed signedness (no -Wsign-compare surprises).
template <typename Op, typename A, typename B>
constexpr bool CompareValues(const A& a, const B& b) {
  if constexpr (std::is_integral_v<A> && std::is_integral_v<B> && !std::is_same_v<A, bool> &&
                !std::is_same_v<B, bool> && std::is_signed_v<A> != std::is_signed_v<B>) {
    if constexpr (std::is_signed_v<A>) {
      if (a < 0) return Op()(-1, 0);  // a below every unsigned b
      return Op()(static_cast<uintmax_t>(a), static_cast<uintmax_t>(b));
    } else {
      if (b < 0) return Op()(0, -1);
      return Op()(static_cast<uintmax_t>(a), static_cast<uintmax_t>(b));
    }
  } else {
    return Op()(a, b);
  }
}

template <typename Op, typename A, typename B>
CheckOpResult CheckOp(const A& a, const B& b) {
  CheckOpResult r;
  r.ok = CompareValues<Op>(a, b);
  if (!r.ok) {
    std::ostringstream os;
    PrintCheckValue(os, a);
    os << " vs ";
    PrintCheckValue(os, b);
    r.values = os.str();
  }
  return r;
}

struct OpEq {
  template <typename A, typename B>
  constexpr bool operator()(const A& a, const B& b) const {
    return a == b;
  }
};
struct OpNe {
  template <typename A, typename B>
  constexpr bool operator()(const A& a, const B& b) const {
    return a != b;
  }
};
struct OpLt {
  template <typename A, typename B>
  constexpr bool operator()(const A& a, const B& b) const {
    return a < b;
  }
};
struct OpLe {
  template <typename A, typename B>
  constexpr bool operator()(const A& a, const B& b) const {
    return a <= b;
  }
};
struct OpGt {
  template <typename A, typename B>
  constexpr bool operator()(const A& a, const B& b) const {
    return a > b;
  }
};
struct OpGe {
  template <typename A, typename B>
  constexpr bool operator()(const A& a, const B& b) const {
    return a >= b;
  }
};

}  // namespace internal
}  // namespace rim

#define RIM_CHECK(condition) \
  if (condition) {           \
  } else                     \
    ::rim::internal::CheckFailure(__FILE__, __LINE__, #condition)

// Unconditional failure with a message: RIM_FAIL() << "unknown model " << name;
#define RIM_FAIL() ::rim::internal::CheckFailure(__FILE__, __LINE__, nullptr)

// Comparison checks that print both values: RIM_CHECK_GT(o.lr, 0) << "learning rate";
#define RIM_CHECK_OP_(op_type, op_text, a, b)                                \
  if (const ::rim::internal::CheckOpResult rim_check_op_result_ =            \
          ::rim::internal::CheckOp<op_type>((a), (b));                       \
      rim_check_op_result_.ok) {                                             \
  } else                                                                     \
    ::rim::internal::CheckFailure(__FILE__, __LINE__, #a " " op_text " " #b, \
                                  rim_check_op_result_.values)

#define RIM_CHECK_EQ(a, b) RIM_CHECK_OP_(::rim::internal::OpEq, "==", a, b)
#define RIM_CHECK_NE(a, b) RIM_CHECK_OP_(::rim::internal::OpNe, "!=", a, b)
#define RIM_CHECK_LT(a, b) RIM_CHECK_OP_(::rim::internal::OpLt, "<", a, b)
#define RIM_CHECK_LE(a, b) RIM_CHECK_OP_(::rim::internal::OpLe, "<=", a, b)
#define RIM_CHECK_GT(a, b) RIM_CHECK_OP_(::rim::internal::OpGt, ">", a, b)
#define RIM_CHECK_GE(a, b) RIM_CHECK_OP_(::rim::internal::OpGe, ">=", a, b)
