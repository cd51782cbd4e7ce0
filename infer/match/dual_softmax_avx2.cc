// AVX2 + FMA build of the dual-softmax kernels (dual_softmax_simd.h). Compiled with -mavx2
// -mfma -ffp-contract=off; entered only after a CPU check.
#include <immintrin.h>

#include "infer/match/dual_softmax_simd.h"

namespace {

struct V8 {
  using T = __m256;
  static constexpr int kWidth = 8;
  static __m256i Lanes(int k) {
    return _mm256_cmpgt_epi32(_mm256_set1_epi32(k), _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7));
  }
  static T Load(const float* p) { return _mm256_loadu_ps(p); }
  static T LoadTail(const float* p, int k, float fill) {
    const __m256i lanes = Lanes(k);
    return _mm256_blendv_ps(_mm256_set1_ps(fill), _mm256_maskload_ps(p, lanes),
                            _mm256_castsi256_ps(lanes));
  }
  static void Store(float* p, T v) { _mm256_storeu_ps(p, v); }
  static void StoreTail(float* p, int k, T v) { _mm256_maskstore_ps(p, Lanes(k), v); }
  static T Set1(float x) { return _mm256_set1_ps(x); }
  static T Add(T a, T b) { return _mm256_add_ps(a, b); }
  static T Sub(T a, T b) { return _mm256_sub_ps(a, b); }
  static T Mul(T a, T b) { return _mm256_mul_ps(a, b); }
  static T Max(T a, T b) { return _mm256_max_ps(a, b); }
  static T Min(T a, T b) { return _mm256_min_ps(a, b); }
  static T ZeroTail(T v, int k) { return _mm256_and_ps(v, _mm256_castsi256_ps(Lanes(k))); }
  static uint32_t EqMask(T a, T b) {
    return static_cast<uint32_t>(_mm256_movemask_ps(_mm256_cmp_ps(a, b, _CMP_EQ_OQ)));
  }
  static __m128 Half(T v, __m128 (*op)(__m128, __m128)) {
    __m128 x = op(_mm256_castps256_ps128(v), _mm256_extractf128_ps(v, 1));
    x = op(x, _mm_movehl_ps(x, x));
    return op(x, _mm_shuffle_ps(x, x, 1));
  }
  static uint32_t GtMask(T a, T b) {
    return static_cast<uint32_t>(_mm256_movemask_ps(_mm256_cmp_ps(a, b, _CMP_GT_OQ)));
  }
  static float ReduceAdd(T v) {
    return _mm_cvtss_f32(Half(v, [](__m128 a, __m128 b) { return _mm_add_ps(a, b); }));
  }
  static float ReduceMax(T v) {
    return _mm_cvtss_f32(Half(v, [](__m128 a, __m128 b) { return _mm_max_ps(a, b); }));
  }
  static float ReduceMin(T v) {
    return _mm_cvtss_f32(Half(v, [](__m128 a, __m128 b) { return _mm_min_ps(a, b); }));
  }
  static T Fmadd(T a, T b, T c) { return _mm256_fmadd_ps(a, b, c); }
  static T Fnmadd(T a, T b, T c) { return _mm256_fnmadd_ps(a, b, c); }
  static T RoundNearest(T x) {
    return _mm256_round_ps(x, _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
  }
  // n in [-126, 127] (Exp's clamp): 2^n is (n + 127) << 23 as float bits.
  static T MulPow2(T a, T n) {
    const __m256i bits =
        _mm256_slli_epi32(_mm256_add_epi32(_mm256_cvtps_epi32(n), _mm256_set1_epi32(127)), 23);
    return _mm256_mul_ps(a, _mm256_castsi256_ps(bits));
  }
};

}  // namespace

namespace rim::match::detail {
const DualSoftmaxKernels* DualSoftmaxKernelsAvx2Build() { return MakeKernels<V8>("avx2"); }
}  // namespace rim::match::detail
