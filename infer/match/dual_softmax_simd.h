// The dual-softmax kernels, written once over a SIMD wrapper V (dual_softmax_avx512.cc,
// dual_softmax_avx2.cc). Included only by those files, which are compiled for their ISA with FMA
// contraction off: everything here has internal linkage, so no ISA-specific code can leak into
// another translation unit through the linker.
//
// V provides: using T; kWidth; Load, LoadTail (first k lanes, the others `fill`), Store,
// StoreTail, Set1, Add, Sub, Mul, Max, ZeroTail (lanes >= k set to 0), EqMask / GtMask (bit per
// lane),
// ReduceAdd, ReduceMax, ReduceMin, Min, Exp.
#pragma once

#include <cstdint>

#include "infer/match/dual_softmax_kernels.h"

namespace {  // NOLINT(build/namespaces): internal linkage per ISA translation unit

constexpr float kInf = __builtin_inff();

// exp(x) to ~1 ulp on [-87, 88]: x = n ln2 + r (ln2 in two parts), a degree-7 polynomial for
// exp(r) on |r| <= ln2 / 2 (the classic single-precision minimax coefficients), times 2^n.
template <class V>
__attribute__((always_inline)) inline typename V::T Exp(typename V::T x) {
  using T = typename V::T;
  x = V::Min(V::Max(x, V::Set1(-87.33654f)), V::Set1(88.0f));
  const T n = V::RoundNearest(V::Mul(x, V::Set1(1.44269504088896341f)));
  T r = V::Fnmadd(n, V::Set1(0.693359375f), x);
  r = V::Fnmadd(n, V::Set1(-2.12194440e-4f), r);
  T p = V::Set1(1.9875691500e-4f);
  p = V::Fmadd(p, r, V::Set1(1.3981999507e-3f));
  p = V::Fmadd(p, r, V::Set1(8.3334519073e-3f));
  p = V::Fmadd(p, r, V::Set1(4.1665795894e-2f));
  p = V::Fmadd(p, r, V::Set1(1.6666665459e-1f));
  p = V::Fmadd(p, r, V::Set1(5.0000001201e-1f));
  p = V::Fmadd(p, V::Mul(r, r), V::Add(r, V::Set1(1.0f)));
  return V::MulPow2(p, n);
}

// Appends the lanes of `c` set in `mask` (index j0 + lane, value) to out_j / out_c at *count,
// storing at most `cap` entries but counting them all.
template <class V>
__attribute__((always_inline)) inline void AppendLanes(int64_t j0, uint32_t mask,
                                                       const typename V::T& c, int64_t cap,
                                                       int32_t* out_j, float* out_c,
                                                       int64_t* count) {
  alignas(64) float lanes[V::kWidth];
  V::Store(lanes, c);
  while (mask != 0) {
    const int k = __builtin_ctz(mask);
    mask &= mask - 1;
    if (*count < cap) {
      out_j[*count] = static_cast<int32_t>(j0 + k);
      out_c[*count] = lanes[k];
    }
    ++*count;
  }
}

template <class V>
void RowStats(const float* s, int64_t m, int64_t i0, int64_t i1, float scale, float shift,
              float feasible_offset, int64_t cap, float* lr, float* col_sum, float* col_max,
              int32_t* cand_count, int32_t* cand_j, float* cand_c) {
  using T = typename V::T;
  constexpr int64_t w = V::kWidth;
  const int64_t full = m / w * w;
  const int tail = static_cast<int>(m - full);
  const T vscale = V::Set1(scale), vshift = V::Set1(shift);
  for (int64_t i = i0; i < i1; ++i) {
    const float* row = s + i * m;
    // `finite` sums c - c: 0 unless some c is NaN or infinite (Exp clamps those silently).
    T acc = V::Set1(0.0f), finite = V::Set1(0.0f);
    for (int64_t j = 0; j < full; j += w) {
      const T c = V::Mul(V::Load(row + j), vscale);
      const T e = Exp<V>(V::Sub(c, vshift));
      acc = V::Add(acc, e);
      finite = V::Add(finite, V::Sub(c, c));
      V::Store(col_sum + j, V::Add(V::Load(col_sum + j), e));
    }
    if (tail > 0) {
      const T c = V::Mul(V::LoadTail(row + full, tail, 0.0f), vscale);
      const T e = V::ZeroTail(Exp<V>(V::Sub(c, vshift)), tail);
      acc = V::Add(acc, e);
      finite = V::Add(finite, V::Sub(c, c));
      V::StoreTail(col_sum + full, tail, V::Add(V::LoadTail(col_sum + full, tail, 0.0f), e));
    }
    // A non-finite correlation makes lr NaN, which the caller turns into the torch-op path.
    const float l = V::ReduceAdd(finite) == 0.0f ? shift + __builtin_logf(V::ReduceAdd(acc))
                                                 : __builtin_nanf("");
    lr[i] = l;
    const T half = V::Set1(l * 0.5f);
    const T feasible = V::Set1(l + feasible_offset);
    int64_t count = 0;
    int32_t* row_j = cand_j + i * cap;
    float* row_c = cand_c + i * cap;
    auto collect = [&](int64_t j0, uint32_t mask, const T& c) {
      AppendLanes<V>(j0, mask, c, cap, row_j, row_c, &count);
    };
    for (int64_t j = 0; j < full; j += w) {
      const T c = V::Mul(V::Load(row + j), vscale);
      V::Store(col_max + j, V::Max(V::Load(col_max + j), V::Sub(c, half)));
      const uint32_t mask = V::GtMask(c, feasible);
      if (mask != 0) collect(j, mask, c);
    }
    if (tail > 0) {
      const T c = V::Mul(V::LoadTail(row + full, tail, 0.0f), vscale);
      V::StoreTail(col_max + full, tail,
                   V::Max(V::LoadTail(col_max + full, tail, -kInf), V::Sub(c, half)));
      const uint32_t mask = V::GtMask(c, feasible) & ((1u << tail) - 1u);
      if (mask != 0) collect(full, mask, c);
    }
    cand_count[i] = static_cast<int32_t>(count);
  }
}

template <class V>
int64_t RowMatches(const float* row, int64_t m, float scale, const float* half_lc, float half_lr,
                   const float* col_max, int32_t* out_j, float* out_c) {
  using T = typename V::T;
  constexpr int64_t w = V::kWidth;
  const int64_t full = m / w * w;
  const int tail = static_cast<int>(m - full);
  const T vscale = V::Set1(scale);
  // Padding lanes: c = 0 and half_lc = +inf give d = -inf, below every real d.
  T best = V::Set1(-kInf);
  for (int64_t j = 0; j < full; j += w) {
    best = V::Max(best, V::Sub(V::Mul(V::Load(row + j), vscale), V::Load(half_lc + j)));
  }
  if (tail > 0) {
    best = V::Max(best, V::Sub(V::Mul(V::LoadTail(row + full, tail, 0.0f), vscale),
                               V::LoadTail(half_lc + full, tail, kInf)));
  }
  const T vbest = V::Set1(V::ReduceMax(best));
  const T vhalf = V::Set1(half_lr);
  int64_t count = 0;
  auto emit = [&](int64_t j0, uint32_t mask, const T& c) {
    AppendLanes<V>(j0, mask, c, m, out_j, out_c, &count);
  };
  for (int64_t j = 0; j < full; j += w) {
    const T c = V::Mul(V::Load(row + j), vscale);
    uint32_t mask = V::EqMask(V::Sub(c, V::Load(half_lc + j)), vbest);
    if (mask == 0) continue;
    mask &= V::EqMask(V::Sub(c, vhalf), V::Load(col_max + j));
    if (mask != 0) emit(j, mask, c);
  }
  if (tail > 0) {
    const T c = V::Mul(V::LoadTail(row + full, tail, 0.0f), vscale);
    uint32_t mask = V::EqMask(V::Sub(c, V::LoadTail(half_lc + full, tail, kInf)), vbest);
    mask &= V::EqMask(V::Sub(c, vhalf), V::LoadTail(col_max + full, tail, kInf));
    mask &= (1u << tail) - 1u;
    if (mask != 0) emit(full, mask, c);
  }
  return count;
}

template <class V>
void MinMax(const float* x, int64_t count, float* lo, float* hi) {
  using T = typename V::T;
  constexpr int64_t w = V::kWidth;
  const int64_t full = count / w * w;
  const int tail = static_cast<int>(count - full);
  T vlo = V::Set1(kInf), vhi = V::Set1(-kInf);
  for (int64_t j = 0; j < full; j += w) {
    const T v = V::Load(x + j);
    vlo = V::Min(vlo, v);
    vhi = V::Max(vhi, v);
  }
  if (tail > 0) {
    vlo = V::Min(vlo, V::LoadTail(x + full, tail, kInf));
    vhi = V::Max(vhi, V::LoadTail(x + full, tail, -kInf));
  }
  *lo = V::ReduceMin(vlo);
  *hi = V::ReduceMax(vhi);
}

template <class V>
const rim::match::detail::DualSoftmaxKernels* MakeKernels(const char* isa) {
  static const rim::match::detail::DualSoftmaxKernels k{isa, &RowStats<V>, &RowMatches<V>,
                                                        &MinMax<V>};
  return &k;
}

}  // namespace
