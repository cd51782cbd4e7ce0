// SIMD kernels of the CPU dual-softmax matcher (internal to infer/match; DualSoftmaxMatch is the
// interface). They work on one pair's raw correlation S = A B^T (n x m, row-major, row stride m)
// and apply the inverse temperature themselves: c_ij = fl(S_ij * scale), the same float product
// as the official `corr * inv_temperature`.
//
// With log P_ij = 2 c_ij - lr_i - lc_j (lr, lc: row and column log-sum-exps of c), P_ij is the
// maximum of row i iff c_ij - lc_j / 2 is, and of column j iff c_ij - lr_i / 2 is. The kernels
// evaluate exp(c_ij - shift) once per element, with one fixed shift (a bound on every c_ij, so
// nothing overflows and, as long as the spread of c stays below ~80, nothing underflows), sum it
// along rows and columns, and then sweep the rows for their maxima. No probability matrix is
// formed.
//
// Built for AVX-512 and AVX2 (FMA contraction off, so every comparison sees the same rounded
// values in every pass); SelectDualSoftmaxKernels() picks one for the running CPU.
#pragma once

#include <cstdint>

namespace rim::match::detail {

struct DualSoftmaxKernels {
  const char* isa;  // "avx512" | "avx2"

  // Rows [i0, i1) of S: lr[i] = shift + log(sum_j exp(c_ij - shift)); col_sum[j] += exp(c_ij -
  // shift) (accumulated over the rows, in row order); col_max[j] = max(col_max[j], c_ij - lr_i/2)
  // with lr_i / 2 rounded to float (the caller initialises col_sum to 0 and col_max to -inf);
  // lr[i] is NaN when row i holds a NaN or infinite c.
  // Also lists each row's elements with c_ij > lr_i + feasible_offset (j ascending, with c_ij):
  // cand_count[i] of them, the first `cap` stored at cand_j / cand_c + i * cap.
  void (*row_stats)(const float* s, int64_t m, int64_t i0, int64_t i1, float scale, float shift,
                    float feasible_offset, int64_t cap, float* lr, float* col_sum, float* col_max,
                    int32_t* cand_count, int32_t* cand_j, float* cand_c);

  // Row `s_row` (m values): the j maximising d_j = c_j - half_lc[j] (all of them on exact ties)
  // for which also c_j - half_lr == col_max[j]. Writes those j (ascending) and their c_j; returns
  // how many. `out_j` / `out_c` hold m entries.
  int64_t (*row_matches)(const float* s_row, int64_t m, float scale, const float* half_lc,
                         float half_lr, const float* col_max, int32_t* out_j, float* out_c);

  // Minimum and maximum of `count` values (NaN-free input assumed; NaN is caught by the caller
  // through non-finite statistics).
  void (*min_max)(const float* x, int64_t count, float* lo, float* hi);
};

// The kernels for this CPU, or nullptr when it has neither AVX-512 (F, DQ, BW) nor AVX2 + FMA
// (or the build is not x86-64): callers then use the torch-op path.
const DualSoftmaxKernels* SelectDualSoftmaxKernels();

// Makes SelectDualSoftmaxKernels() return `kernels` (nullptr: the scalar path) until called
// again with `restore`; returns what it replaced. For tests that run every build on one CPU.
struct KernelOverride {
  bool active = false;
  const DualSoftmaxKernels* kernels = nullptr;
};
KernelOverride OverrideDualSoftmaxKernels(KernelOverride next);

// Individual builds (nullptr when not compiled in or the CPU lacks them), for tests.
const DualSoftmaxKernels* DualSoftmaxKernelsAvx512();
const DualSoftmaxKernels* DualSoftmaxKernelsAvx2();

}  // namespace rim::match::detail
