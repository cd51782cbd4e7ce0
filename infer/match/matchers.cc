#include "infer/match/matchers.h"

#include <ATen/Parallel.h>
#include <torch/torch.h>

#include <cmath>
#include <limits>

#include <algorithm>
#include <vector>

#include "data/core/check.h"
#include "infer/match/dual_softmax_kernels.h"

namespace rim::match {
namespace {

using torch::indexing::Slice;

// (N, C) -> (1, N, C); checks (B, N, C) pairs agree in batch and width.
std::pair<at::Tensor, at::Tensor> AsBatched(const at::Tensor& a, const at::Tensor& b,
                                            const char* what) {
  RIM_CHECK(a.defined() && b.defined()) << what << ": undefined descriptors";
  RIM_CHECK(a.dim() == b.dim() && (a.dim() == 2 || a.dim() == 3))
      << what << ": descriptors must both be (N, C) or (B, N, C), got " << a.sizes() << " and "
      << b.sizes();
  at::Tensor a3 = a.dim() == 2 ? a.unsqueeze(0) : a;
  at::Tensor b3 = b.dim() == 2 ? b.unsqueeze(0) : b;
  RIM_CHECK(a3.size(0) == b3.size(0))
      << what << ": batch sizes differ: " << a3.sizes() << " vs " << b3.sizes();
  RIM_CHECK(a3.size(2) == b3.size(2))
      << what << ": descriptor widths differ: " << a3.sizes() << " vs " << b3.sizes();
  RIM_CHECK_EQ(a3.device(), b3.device()) << what << ": descriptors on different devices";
  RIM_CHECK(at::isFloatingType(a3.scalar_type()) && a3.scalar_type() == b3.scalar_type())
      << what << ": descriptors must share one floating dtype";
  return {a3, b3};
}

// The official normalisation: x / x.norm(dim=-1, keepdim=True).
at::Tensor L2Normalize(const at::Tensor& x) { return x / x.norm(2, {-1}, true); }

// A B^T, the descriptors L2-normalised first when `normalize` (the official einsum's product).
at::Tensor RawCorrelation(const at::Tensor& a, const at::Tensor& b, bool normalize) {
  at::Tensor an = normalize ? L2Normalize(a) : a;
  at::Tensor bn = normalize ? L2Normalize(b) : b;
  return at::matmul(an, bn.transpose(-1, -2));
}

at::Tensor Correlation(const at::Tensor& a, const at::Tensor& b, bool normalize,
                       double inv_temperature) {
  at::Tensor corr = RawCorrelation(a, b, normalize);
  if (inv_temperature != 1.0) corr.mul_(inv_temperature);
  return corr;
}

Matches EmptyMatches(const at::TensorOptions& float_options) {
  Matches m;
  m.indices = torch::zeros({0, 3}, float_options.dtype(torch::kLong));
  m.scores = torch::zeros({0}, float_options);
  return m;
}

// CPU float32 path. In the log domain, log P_ij = 2 c_ij - lr_i - lc_j with lr, lc the row and
// column log-sum-exps, so P_ij is the maximum of row i iff t_ij = c_ij - lc_j / 2 is, and the
// maximum of column j iff u_ij = c_ij - lr_i / 2 is. One parallel sweep over the correlation
// finds each row's maxima of t (all of them: exact ties are kept, as the official mask keeps them)
// and the column maxima of u; no probability matrix is formed at all. P is evaluated only at the
// candidates (in double) for the threshold and the score.
Matches DualSoftmaxMatchCpu(const at::Tensor& corr_in, double threshold) {
  at::Tensor corr = corr_in.contiguous();
  const int64_t batch = corr.size(0), n = corr.size(1), m = corr.size(2);
  at::Tensor lr = at::logsumexp(corr, {2}).contiguous();  // (B, N)
  at::Tensor lc = at::logsumexp(corr, {1}).contiguous();  // (B, M)
  at::Tensor hlr = (lr * 0.5).contiguous(), hlc = (lc * 0.5).contiguous();
  std::vector<int64_t> out_idx;
  std::vector<float> out_score;
  const int threads = std::max(1, at::get_num_threads());
  for (int64_t b = 0; b < batch; ++b) {
    const float* c = corr.data_ptr<float>() + b * n * m;
    const float* hr = hlr.data_ptr<float>() + b * n;
    const float* hc = hlc.data_ptr<float>() + b * m;
    const float* lrb = lr.data_ptr<float>() + b * n;
    const float* lcb = lc.data_ptr<float>() + b * m;
    std::vector<std::vector<float>> col_max(
        threads, std::vector<float>(m, -std::numeric_limits<float>::infinity()));
    std::vector<std::vector<int32_t>> row_cands(n);
    at::parallel_for(0, n, 16, [&](int64_t begin, int64_t end) {
      float* cm = col_max[at::get_thread_num() % threads].data();
      for (int64_t i = begin; i < end; ++i) {
        const float* row = c + i * m;
        float best = -std::numeric_limits<float>::infinity();
        for (int64_t j = 0; j < m; ++j) best = std::max(best, row[j] - hc[j]);
        const float h = hr[i];
        for (int64_t j = 0; j < m; ++j) {
          if (row[j] - hc[j] == best) row_cands[i].push_back(static_cast<int32_t>(j));
          cm[j] = std::max(cm[j], row[j] - h);
        }
      }
    });
    std::vector<float> cmax(m, -std::numeric_limits<float>::infinity());
    for (const auto& cm : col_max) {
      for (int64_t j = 0; j < m; ++j) cmax[j] = std::max(cmax[j], cm[j]);
    }
    for (int64_t i = 0; i < n; ++i) {
      const float* row = c + i * m;
      for (int32_t j : row_cands[i]) {
        if (row[j] - hr[i] != cmax[j]) continue;
        const double p = std::exp(2.0 * row[j] - double(lrb[i]) - double(lcb[j]));
        if (!(p > threshold)) continue;
        out_idx.insert(out_idx.end(), {b, i, int64_t(j)});
        out_score.push_back(static_cast<float>(p));
      }
    }
  }
  Matches result;
  const int64_t k = static_cast<int64_t>(out_score.size());
  result.indices = torch::from_blob(out_idx.data(), {k, 3}, torch::kLong).clone();
  result.scores = torch::from_blob(out_score.data(), {k}, torch::kFloat).clone();
  return result;
}

// The SIMD path (dual_softmax_kernels.h) on the raw correlation of a CPU float32 batch: one
// pass of exp per element for the row and column log-sum-exps, then the row maxima.
//
// The second step needs only a few elements per row. A match (i, j) has P_ij > threshold, and
// since lc_j >= c_ij that needs c_ij > lr_i + log(threshold): call such elements feasible. Any
// other element k has d_ik = c_ik - lc_k / 2 <= c_ik / 2 <= D_i = (lr_i + log(threshold)) / 2,
// while a match has d_ij > D_i. So a row whose best feasible d exceeds D_i - margin has its
// maximum among its feasible elements, and a row whose best feasible d does not cannot match.
// The first pass lists the feasible elements (with a margin of 0.01 on the bound, for rounding);
// rows with more than kCap of them (a low threshold) are swept in full.
//
// Returns false, leaving `out` alone, when it cannot promise the official selection: non-finite
// statistics (NaN or zero-norm descriptors) or a correlation spread too wide for one exp shift.
bool DualSoftmaxMatchSimd(const detail::DualSoftmaxKernels& k, const at::Tensor& raw_in,
                          const DualSoftmaxOptions& options, Matches* out) {
  at::Tensor raw = raw_in.contiguous();
  const int64_t batch = raw.size(0), n = raw.size(1), m = raw.size(2);
  const float scale = static_cast<float>(options.inv_temperature);
  constexpr float kMaxSpread = 80.0f;                        // exp(-80) is still a normal float
  constexpr int64_t kCap = 32;                               // feasible elements kept per row
  const double log_threshold = std::log(options.threshold);  // -inf for 0: no pruning
  const int64_t parts = std::max<int64_t>(1, std::min<int64_t>(at::get_num_threads(), n / 8));
  std::vector<float> lr(n), lc(m), half_lc(m), col_sum(parts * m), col_max(parts * m);
  std::vector<int32_t> cand_count(n), cand_j(n * kCap);
  std::vector<float> cand_c(n * kCap);
  std::vector<int64_t> idx;
  std::vector<float> score;
  auto part_rows = [&](int64_t p) {
    return std::pair<int64_t, int64_t>(n * p / parts, n * (p + 1) / parts);
  };
  for (int64_t b = 0; b < batch; ++b) {
    const float* s = raw.data_ptr<float>() + b * n * m;
    // The shift bounds every c = S * scale from above; the spread must stay below kMaxSpread.
    float shift = scale;  // |S| <= 1 (to rounding) for normalised descriptors
    if (!options.normalize || 2.0f * scale > kMaxSpread) {
      float lo = 0, hi = 0;
      k.min_max(s, n * m, &lo, &hi);
      const float clo = lo * scale, chi = hi * scale;
      if (!std::isfinite(clo) || !std::isfinite(chi) || chi - clo > kMaxSpread) return false;
      shift = chi;
    }
    // Pruning needs the margin to dominate float rounding of c, lr and lc.
    const bool prune = std::isfinite(log_threshold) && std::fabs(shift) < 1e3f;
    const float feasible_offset =
        prune ? static_cast<float>(log_threshold - 0.01) : -std::numeric_limits<float>::infinity();
    std::fill(col_sum.begin(), col_sum.end(), 0.0f);
    std::fill(col_max.begin(), col_max.end(), -std::numeric_limits<float>::infinity());
    at::parallel_for(0, parts, 1, [&](int64_t p0, int64_t p1) {
      for (int64_t p = p0; p < p1; ++p) {
        auto [i0, i1] = part_rows(p);
        k.row_stats(s, m, i0, i1, scale, shift, feasible_offset, kCap, lr.data(),
                    col_sum.data() + p * m, col_max.data() + p * m, cand_count.data(),
                    cand_j.data(), cand_c.data());
      }
    });
    // Parts combine in a fixed order, so the result does not depend on thread scheduling.
    for (int64_t p = 1; p < parts; ++p) {
      const float* cs = col_sum.data() + p * m;
      const float* cm = col_max.data() + p * m;
      for (int64_t j = 0; j < m; ++j) {
        col_sum[j] += cs[j];
        col_max[j] = std::max(col_max[j], cm[j]);
      }
    }
    for (int64_t j = 0; j < m; ++j) {
      lc[j] = shift + std::log(col_sum[j]);
      half_lc[j] = lc[j] * 0.5f;
      if (!std::isfinite(lc[j])) return false;
    }
    for (int64_t i = 0; i < n; ++i) {
      if (!std::isfinite(lr[i])) return false;
    }
    std::vector<std::vector<int64_t>> part_idx(parts);
    std::vector<std::vector<float>> part_score(parts);
    at::parallel_for(0, parts, 1, [&](int64_t p0, int64_t p1) {
      std::vector<int32_t> js(m);
      std::vector<float> cs(m);
      for (int64_t p = p0; p < p1; ++p) {
        auto [i0, i1] = part_rows(p);
        for (int64_t i = i0; i < i1; ++i) {
          const float half_lr = lr[i] * 0.5f;
          int64_t count = 0;
          if (prune && cand_count[i] <= kCap) {
            const int32_t* rj = cand_j.data() + i * kCap;
            const float* rc = cand_c.data() + i * kCap;
            float best = -std::numeric_limits<float>::infinity();
            for (int32_t q = 0; q < cand_count[i]; ++q) {
              best = std::max(best, rc[q] - half_lc[rj[q]]);
            }
            if (!(best > 0.5 * (double(lr[i]) + log_threshold) - 0.004)) continue;
            for (int32_t q = 0; q < cand_count[i]; ++q) {
              if (rc[q] - half_lc[rj[q]] == best && rc[q] - half_lr == col_max[rj[q]]) {
                js[count] = rj[q];
                cs[count] = rc[q];
                ++count;
              }
            }
          } else {
            count = k.row_matches(s + i * m, m, scale, half_lc.data(), half_lr, col_max.data(),
                                  js.data(), cs.data());
          }
          for (int64_t q = 0; q < count; ++q) {
            const double prob = std::exp(2.0 * cs[q] - double(lr[i]) - double(lc[js[q]]));
            if (!(prob > options.threshold)) continue;
            part_idx[p].insert(part_idx[p].end(), {b, i, int64_t(js[q])});
            part_score[p].push_back(static_cast<float>(prob));
          }
        }
      }
    });
    for (int64_t p = 0; p < parts; ++p) {
      idx.insert(idx.end(), part_idx[p].begin(), part_idx[p].end());
      score.insert(score.end(), part_score[p].begin(), part_score[p].end());
    }
  }
  const int64_t count = static_cast<int64_t>(score.size());
  out->indices = torch::from_blob(idx.data(), {count, 3}, torch::kLong).clone();
  out->scores = torch::from_blob(score.data(), {count}, torch::kFloat).clone();
  return true;
}

}  // namespace

void DualSoftmaxOptions::Check() const {
  RIM_CHECK_GT(inv_temperature, 0) << "dual softmax: inv_temperature must be > 0";
  RIM_CHECK(threshold >= 0 && threshold < 1)
      << "dual softmax: threshold must lie in [0, 1), got " << threshold;
}

void MutualNnOptions::Check() const {
  RIM_CHECK(!std::isnan(min_similarity)) << "mutual NN: min_similarity is NaN";
}

at::Tensor Matches::batch_ids() const { return indices.select(1, 0); }

at::Tensor DualSoftmaxProbabilities(const at::Tensor& desc_a, const at::Tensor& desc_b,
                                    const DualSoftmaxOptions& options) {
  options.Check();
  auto [a, b] = AsBatched(desc_a, desc_b, "dual softmax");
  at::Tensor corr = Correlation(a, b, options.normalize, options.inv_temperature);
  return corr.softmax(-2) * corr.softmax(-1);
}

Matches SelectMutualMaxima(const at::Tensor& P, double threshold) {
  RIM_CHECK_EQ(P.dim(), 3) << "SelectMutualMaxima: P must be (B, N, M), got " << P.sizes();
  if (P.numel() == 0) return EmptyMatches(P.options());
  at::Tensor mask =
      (P == std::get<0>(P.max(-1, true))) * (P == std::get<0>(P.max(-2, true))) * (P > threshold);
  Matches m;
  m.indices = torch::nonzero(mask);
  m.scores = P.index({m.indices.select(1, 0), m.indices.select(1, 1), m.indices.select(1, 2)});
  return m;
}

Matches DualSoftmaxMatch(const at::Tensor& desc_a, const at::Tensor& desc_b,
                         const DualSoftmaxOptions& options) {
  options.Check();
  auto [a, b] = AsBatched(desc_a, desc_b, "dual softmax");
  const int64_t batch = a.size(0), n = a.size(1), m = b.size(1);
  if (batch == 0 || n == 0 || m == 0) return EmptyMatches(a.options());
  const bool cpu_float = a.is_cpu() && a.scalar_type() == torch::kFloat && !options.force_chunked;
  const detail::DualSoftmaxKernels* kernels =
      cpu_float ? detail::SelectDualSoftmaxKernels() : nullptr;
  at::Tensor corr;
  if (kernels != nullptr) {
    corr = RawCorrelation(a, b, options.normalize);
    Matches simd;
    if (DualSoftmaxMatchSimd(*kernels, corr, options, &simd)) return simd;
    if (options.inv_temperature != 1.0) corr.mul_(options.inv_temperature);  // the general path
  } else {
    corr = Correlation(a, b, options.normalize, options.inv_temperature);  // (B, N, M)
    if (cpu_float) return DualSoftmaxMatchCpu(corr, options.threshold);
  }

  // Other devices and dtypes: torch ops on row chunks. Column softmax statistics: max and sum of
  // exp over the rows, chunk by chunk.
  int64_t rows =
      options.chunk_rows > 0 ? options.chunk_rows : std::max<int64_t>(8, (int64_t(1) << 17) / m);
  rows = std::min(rows, n);
  at::Tensor col_max = std::get<0>(corr.max(-2, true));  // (B, 1, M)
  at::Tensor col_sum = torch::zeros_like(col_max);
  for (int64_t r0 = 0; r0 < n; r0 += rows) {
    at::Tensor c = corr.index({Slice(), Slice(r0, std::min(n, r0 + rows))});
    col_sum.add_((c - col_max).exp_().sum(-2, true));
  }

  // P chunk by chunk: candidates are row maxima above the threshold; the running column
  // maximum of P decides which candidates are also column maxima.
  at::Tensor col_max_p = torch::full_like(col_max, -1.0);
  std::vector<at::Tensor> cand_idx, cand_val;
  for (int64_t r0 = 0; r0 < n; r0 += rows) {
    const int64_t r1 = std::min(n, r0 + rows);
    at::Tensor c = corr.index({Slice(), Slice(r0, r1)});
    at::Tensor p = c.softmax(-1);
    p.mul_((c - col_max).exp_().div_(col_sum));
    at::Tensor row_max = std::get<0>(p.max(-1, true));
    col_max_p = torch::maximum(col_max_p, std::get<0>(p.max(-2, true)));
    at::Tensor idx = torch::nonzero((p == row_max).logical_and_(p > options.threshold));
    if (idx.size(0) == 0) continue;
    cand_val.push_back(p.index({idx.select(1, 0), idx.select(1, 1), idx.select(1, 2)}));
    idx.select(1, 1).add_(r0);
    cand_idx.push_back(idx);
  }
  if (cand_idx.empty()) return EmptyMatches(a.options());
  at::Tensor idx = torch::cat(cand_idx);
  at::Tensor val = torch::cat(cand_val);
  at::Tensor is_col_max = val == col_max_p.index({idx.select(1, 0), 0, idx.select(1, 2)});
  idx = idx.index({is_col_max});
  val = val.index({is_col_max});
  if (batch > 1) {  // chunks run over all batches at once: restore (batch, i, j) order
    at::Tensor key = (idx.select(1, 0) * n + idx.select(1, 1)) * m + idx.select(1, 2);
    at::Tensor order = key.argsort();
    idx = idx.index({order});
    val = val.index({order});
  }
  Matches result;
  result.indices = idx;
  result.scores = val;
  return result;
}

Matches MutualNearestNeighbours(const at::Tensor& desc_a, const at::Tensor& desc_b,
                                const MutualNnOptions& options) {
  options.Check();
  auto [a, b] = AsBatched(desc_a, desc_b, "mutual NN");
  const int64_t batch = a.size(0), n = a.size(1), m = b.size(1);
  if (batch == 0 || n == 0 || m == 0) return EmptyMatches(a.options());
  at::Tensor sim = Correlation(a, b, options.normalize, 1.0);  // (B, N, M)
  auto [best_val, best_j] = sim.max(-1);                       // (B, N)
  at::Tensor best_i = std::get<1>(sim.max(-2));                // (B, M)
  at::Tensor back = best_i.gather(1, best_j);                  // (B, N): argmax_i at column j*
  at::Tensor rows = torch::arange(n, best_j.options()).unsqueeze(0).expand({batch, n});
  at::Tensor keep = back == rows;
  if (std::isfinite(options.min_similarity)) keep.logical_and_(best_val > options.min_similarity);
  at::Tensor bi = torch::nonzero(keep);  // (K, 2): batch, i — row-major
  Matches result;
  result.indices = torch::stack(
      {bi.select(1, 0), bi.select(1, 1), best_j.index({bi.select(1, 0), bi.select(1, 1)})}, 1);
  result.scores = best_val.index({bi.select(1, 0), bi.select(1, 1)});
  return result;
}

MatchedKeypoints GatherMatchedKeypoints(const at::Tensor& keypoints_a,
                                        const at::Tensor& keypoints_b, const Matches& matches) {
  at::Tensor ka = keypoints_a.dim() == 2 ? keypoints_a.unsqueeze(0) : keypoints_a;
  at::Tensor kb = keypoints_b.dim() == 2 ? keypoints_b.unsqueeze(0) : keypoints_b;
  RIM_CHECK(ka.dim() == 3 && kb.dim() == 3)
      << "keypoints must be (B, N, 2), got " << keypoints_a.sizes() << " and "
      << keypoints_b.sizes();
  MatchedKeypoints out;
  at::Tensor idx = matches.indices.to(ka.device());
  out.batch_ids = idx.select(1, 0);
  out.matches_a = ka.index({out.batch_ids, idx.select(1, 1)});
  out.matches_b = kb.index({out.batch_ids, idx.select(1, 2)});
  return out;
}

}  // namespace rim::match
