// Numeric precision of a forward pass. "fp32" (the default everywhere) computes in float32;
// "bf16" runs the pass under LibTorch's autocast with bfloat16: matrix products and convolutions
// take bfloat16 inputs (AVX512-BF16 / AMX on recent x86 CPUs, tensor cores on CUDA), while
// reductions and normalisations stay in float32. Outputs meant for storage or comparison should
// be converted back with .to(torch::kFloat32) by the caller.
#pragma once

#include <c10/core/Device.h>
#include <c10/core/ScalarType.h>

#include <string>
#include <thread>

namespace rim {

enum class Precision { kFloat32, kBFloat16 };

// "fp32" | "bf16"; anything else throws rim::Error naming the accepted values.
Precision ParsePrecision(const std::string& name);
std::string PrecisionName(Precision p);

// RAII: autocast on `device`'s type for the lifetime of the guard (nothing for kFloat32); the
// previous autocast state is restored and the cast cache cleared when the outermost guard ends.
class AutocastGuard {
 public:
  AutocastGuard(Precision precision, const c10::Device& device);
  ~AutocastGuard();
  AutocastGuard(const AutocastGuard&) = delete;
  AutocastGuard& operator=(const AutocastGuard&) = delete;

 private:
  bool active_ = false;
  bool cuda_ = false;
  bool was_enabled_ = false;
  c10::ScalarType was_dtype_ = c10::ScalarType::Undefined;
};

// Keeps autocast's cast cache (the bfloat16 copies of float32 weights that need no gradient
// graph) from one AutocastGuard to the next on this thread while the scope lives, so a model
// that runs pass after pass with fixed weights (a localization backend) casts its weights once
// instead of on every pass; the cache is cleared when the scope ends. Only for weights that stay
// as they are while it lives. Nothing for kFloat32, and nothing on another thread than its own.
class AutocastCacheScope {
 public:
  explicit AutocastCacheScope(Precision precision);
  ~AutocastCacheScope();
  AutocastCacheScope(const AutocastCacheScope&) = delete;
  AutocastCacheScope& operator=(const AutocastCacheScope&) = delete;

 private:
  bool active_ = false;
  std::thread::id thread_;
};

}  // namespace rim
