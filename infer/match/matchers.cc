#include "infer/match/matchers.h"

#include <torch/torch.h>

#include <algorithm>
#include <vector>

#include "data/core/check.h"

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
  RIM_CHECK(a3.size(0) == b3.size(0)) << what << ": batch sizes differ: " << a3.sizes() << " vs "
                                      << b3.sizes();
  RIM_CHECK(a3.size(2) == b3.size(2)) << what << ": descriptor widths differ: " << a3.sizes()
                                      << " vs " << b3.sizes();
  RIM_CHECK(a3.device() == b3.device()) << what << ": descriptors on different devices";
  RIM_CHECK(at::isFloatingType(a3.scalar_type()) && a3.scalar_type() == b3.scalar_type())
      << what << ": descriptors must share one floating dtype";
  return {a3, b3};
}

// The official normalisation: x / x.norm(dim=-1, keepdim=True).
at::Tensor L2Normalize(const at::Tensor& x) { return x / x.norm(2, {-1}, true); }

at::Tensor Correlation(const at::Tensor& a, const at::Tensor& b, bool normalize,
                       double inv_temperature) {
  at::Tensor an = normalize ? L2Normalize(a) : a;
  at::Tensor bn = normalize ? L2Normalize(b) : b;
  at::Tensor corr = at::matmul(an, bn.transpose(-1, -2));
  if (inv_temperature != 1.0) corr.mul_(inv_temperature);
  return corr;
}

Matches EmptyMatches(const at::TensorOptions& float_options) {
  Matches m;
  m.indices = torch::zeros({0, 3}, float_options.dtype(torch::kLong));
  m.scores = torch::zeros({0}, float_options);
  return m;
}

}  // namespace

void DualSoftmaxOptions::Check() const {
  RIM_CHECK(inv_temperature > 0) << "dual softmax: inv_temperature must be > 0, got "
                                 << inv_temperature;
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
  RIM_CHECK(P.dim() == 3) << "SelectMutualMaxima: P must be (B, N, M), got " << P.sizes();
  if (P.numel() == 0) return EmptyMatches(P.options());
  at::Tensor mask = (P == std::get<0>(P.max(-1, true))) * (P == std::get<0>(P.max(-2, true))) *
                    (P > threshold);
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
  at::Tensor corr = Correlation(a, b, options.normalize, options.inv_temperature);  // (B, N, M)

  // Column softmax statistics: max and sum of exp over the rows, chunk by chunk.
  int64_t rows = options.chunk_rows > 0 ? options.chunk_rows
                                        : std::max<int64_t>(8, (int64_t(1) << 17) / m);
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
  at::Tensor is_col_max =
      val == col_max_p.index({idx.select(1, 0), 0, idx.select(1, 2)});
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
