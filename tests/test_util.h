// Helpers for tests: the reference fixture root, scratch directories, the error a call throws,
// and tensor comparisons (templates, so torch-free tests include this header without torch).
#pragma once

#include <gtest/gtest.h>

#include <cstdint>
#include <functional>
#include <sstream>
#include <string>
#include <type_traits>

namespace rim::test {

// $RIM_REFERENCE_DIR when set, else ../shared/reference beside the source tree.
std::string ReferenceDir();

// A fresh empty directory under the system temp dir, removed by the caller's TearDown if wanted.
std::string MakeTempDir(const std::string& tag);

// The source tree root (for data files committed with the tests).
std::string SourceDir();

// The rim::Error message `f` throws, "" when it returns; another exception type gives
// "NOT A rim::Error: <what>" (so a test looking for words in the message fails and says why).
std::string ErrorOf(const std::function<void()>& f);

// Largest |a - b| of two tensors of the same shape (at::Tensor; any dtype or device, compared in
// double on the CPU); 0 for empty tensors.
template <typename Tensor>
double MaxAbs(const Tensor& a, const Tensor& b) {
  using ScalarType = std::decay_t<decltype(a.scalar_type())>;
  if (a.numel() == 0 && b.numel() == 0) return 0.0;
  return (a.detach().cpu().to(ScalarType::Double) - b.detach().cpu().to(ScalarType::Double))
      .abs()
      .max()
      .template item<double>();
}

// EXPECT_TRUE(AllNear(got, want, atol[, rtol])): same shape, finite, and
// |got - want| <= atol + rtol |want| everywhere; a failure names the shapes, the largest error and
// how many elements exceed the tolerance.
template <typename Tensor>
::testing::AssertionResult AllNear(const Tensor& got, const Tensor& want, double atol,
                                   double rtol = 0) {
  using ScalarType = std::decay_t<decltype(got.scalar_type())>;
  if (got.sizes() != want.sizes()) {
    std::ostringstream why;
    why << "shape " << got.sizes() << ", expected " << want.sizes();
    return ::testing::AssertionFailure() << why.str();
  }
  if (got.numel() == 0) return ::testing::AssertionSuccess();
  const Tensor g = got.detach().cpu().to(ScalarType::Double);
  const Tensor w = want.detach().cpu().to(ScalarType::Double);
  const Tensor err = (g - w).abs();
  const int64_t bad = (err > atol + rtol * w.abs()).sum().template item<int64_t>();
  const int64_t non_finite = g.isfinite().logical_not().sum().template item<int64_t>();
  if (bad == 0 && non_finite == 0) return ::testing::AssertionSuccess();
  return ::testing::AssertionFailure()
         << "max |got - want| = " << err.max().template item<double>() << " > " << atol << " + "
         << rtol << " |want| at " << bad << " of " << got.numel() << " elements"
         << (non_finite ? " (" + std::to_string(non_finite) + " non-finite)" : "");
}

}  // namespace rim::test
