#include "infer/match/dual_softmax_kernels.h"

#include <atomic>

namespace rim::match::detail {
#if RIM_DUAL_SOFTMAX_SIMD
// Defined in dual_softmax_avx512.cc / dual_softmax_avx2.cc.
const DualSoftmaxKernels* DualSoftmaxKernelsAvx512Build();
const DualSoftmaxKernels* DualSoftmaxKernelsAvx2Build();
#endif

namespace {
std::atomic<bool> override_active{false};
std::atomic<const DualSoftmaxKernels*> override_kernels{nullptr};
}  // namespace

KernelOverride OverrideDualSoftmaxKernels(KernelOverride next) {
  KernelOverride previous{override_active.load(), override_kernels.load()};
  override_kernels.store(next.kernels);
  override_active.store(next.active);
  return previous;
}

const DualSoftmaxKernels* DualSoftmaxKernelsAvx512() {
#if RIM_DUAL_SOFTMAX_SIMD
  __builtin_cpu_init();
  if (__builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512dq") &&
      __builtin_cpu_supports("avx512bw")) {
    return DualSoftmaxKernelsAvx512Build();
  }
#endif
  return nullptr;
}

const DualSoftmaxKernels* DualSoftmaxKernelsAvx2() {
#if RIM_DUAL_SOFTMAX_SIMD
  __builtin_cpu_init();
  if (__builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma")) {
    return DualSoftmaxKernelsAvx2Build();
  }
#endif
  return nullptr;
}

const DualSoftmaxKernels* SelectDualSoftmaxKernels() {
  if (override_active.load()) return override_kernels.load();
  static const DualSoftmaxKernels* const detected =
      DualSoftmaxKernelsAvx512() != nullptr ? DualSoftmaxKernelsAvx512() : DualSoftmaxKernelsAvx2();
  return detected;
}

}  // namespace rim::match::detail
