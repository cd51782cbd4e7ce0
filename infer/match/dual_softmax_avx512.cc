// AVX-512 (F, DQ, BW) build of the dual-softmax kernels (dual_softmax_simd.h). Compiled with
// -mavx512f -mavx512dq -mavx512bw -mfma -ffp-contract=off; entered only after a CPU check.
#include <immintrin.h>

#include "infer/match/dual_softmax_simd.h"

namespace {

struct V16 {
  using T = __m512;
  static constexpr int kWidth = 16;
  static __mmask16 Lanes(int k) { return static_cast<__mmask16>((1u << k) - 1u); }
  static T Load(const float* p) { return _mm512_loadu_ps(p); }
  static T LoadTail(const float* p, int k, float fill) {
    return _mm512_mask_loadu_ps(_mm512_set1_ps(fill), Lanes(k), p);
  }
  static void Store(float* p, T v) { _mm512_storeu_ps(p, v); }
  static void StoreTail(float* p, int k, T v) { _mm512_mask_storeu_ps(p, Lanes(k), v); }
  static T Set1(float x) { return _mm512_set1_ps(x); }
  static T Add(T a, T b) { return _mm512_add_ps(a, b); }
  static T Sub(T a, T b) { return _mm512_sub_ps(a, b); }
  static T Mul(T a, T b) { return _mm512_mul_ps(a, b); }
  static T Max(T a, T b) { return _mm512_max_ps(a, b); }
  static T Min(T a, T b) { return _mm512_min_ps(a, b); }
  static T ZeroTail(T v, int k) { return _mm512_maskz_mov_ps(Lanes(k), v); }
  static uint32_t EqMask(T a, T b) { return _mm512_cmp_ps_mask(a, b, _CMP_EQ_OQ); }
  static uint32_t GtMask(T a, T b) { return _mm512_cmp_ps_mask(a, b, _CMP_GT_OQ); }
  static float ReduceAdd(T v) { return _mm512_reduce_add_ps(v); }
  static float ReduceMax(T v) { return _mm512_reduce_max_ps(v); }
  static float ReduceMin(T v) { return _mm512_reduce_min_ps(v); }
  static T Fmadd(T a, T b, T c) { return _mm512_fmadd_ps(a, b, c); }
  static T Fnmadd(T a, T b, T c) { return _mm512_fnmadd_ps(a, b, c); }
  static T RoundNearest(T x) {
    return _mm512_roundscale_ps(x, _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
  }
  static T MulPow2(T a, T n) { return _mm512_scalef_ps(a, n); }
};

}  // namespace

namespace rim::match::detail {
const DualSoftmaxKernels* DualSoftmaxKernelsAvx512Build() { return MakeKernels<V16>("avx512"); }
}  // namespace rim::match::detail
