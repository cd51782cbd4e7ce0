// Descriptor matchers for local features (Section 3.4 of the RIM paper: the query's keypoint
// descriptors are matched against each retrieved reference view before USAC re-ranking and PnP).
//
// Both matchers are batched over candidate pairs: descriptors are (B, N, C) and (B, M, C) (a
// (N, C) / (M, C) pair is treated as B = 1), the result lists every match as (batch, i, j) in
// row-major order — exactly the order of torch.nonzero on a (B, N, M) mask — with its score.
// They run on whatever device the descriptors live on.
#pragma once

#include <ATen/core/Tensor.h>

#include <limits>

namespace rim::match {

// DeDoDe's DualSoftMaxMatcher.match (DeDoDe/matchers/dual_softmax_matcher.py, utils.py):
//   corr = A B^T * inv_temperature (A, B L2-normalised first when `normalize`),
//   P = softmax(corr, dim=-2) * softmax(corr, dim=-1),
//   (i, j) matches when P_ij is the maximum of its row AND of its column AND P_ij > threshold.
// Defaults are those of DeDoDe's demo scripts (the class's own defaults are false, 1, 0).
struct DualSoftmaxOptions {
  bool normalize = true;          // divide each descriptor by its L2 norm (x / ||x||, no epsilon)
  double inv_temperature = 20.0;  // multiplies the correlation before both softmaxes; > 0
  double threshold = 0.01;        // strict lower bound on P for a match; in [0, 1)
  // Rows of P processed at a time by the fused path (bounds the working set to
  // chunk_rows x M); <= 0 picks a size from M.
  int64_t chunk_rows = 0;
  // Use the chunked torch-op path on CPU too (it is the path of CUDA and non-float32 inputs;
  // CPU float32 otherwise uses the SIMD kernels, or a fused log-domain sweep without them).
  bool force_chunked = false;
  void Check() const;
};

// Mutual nearest neighbours on the similarity A B^T (cosine when `normalize`).
struct MutualNnOptions {
  bool normalize = true;  // L2-normalise the descriptors first
  // Keep a mutual pair only when its similarity is > min_similarity (-inf keeps all).
  double min_similarity = -std::numeric_limits<double>::infinity();
  void Check() const;
};

// Matches of a batch of descriptor-set pairs.
struct Matches {
  at::Tensor indices;  // (K, 3) int64: (batch, index in A, index in B), row-major (nonzero) order
  at::Tensor scores;   // (K,) float32: P_ij for the dual softmax, the similarity for MNN
  int64_t size() const { return indices.defined() ? indices.size(0) : 0; }
  at::Tensor batch_ids() const;  // (K,) = indices[:, 0]
};

// The full (B, N, M) dual-softmax probability matrix, computed as the official code does
// (two softmaxes and their product). For tests and for callers that want P itself.
at::Tensor DualSoftmaxProbabilities(const at::Tensor& desc_a, const at::Tensor& desc_b,
                                    const DualSoftmaxOptions& options = {});

// Dual-softmax matches without a second full probability matrix: the correlation is computed
// once. On CPU (float32) no P is formed at all: in the log domain (log P = 2 corr - lse_rows -
// lse_cols) AVX-512 / AVX2 kernels take one exp per element for both log-sum-exps and one sweep
// for the row and column maxima (dual_softmax_kernels.h); CPUs without them use torch's
// logsumexp and a scalar sweep. Elsewhere (CUDA, other dtypes, or inputs the kernels decline:
// NaN, or a correlation spread over 80) P is formed chunk by chunk of rows while the row maxima,
// candidate pairs and running column maxima are collected. The selected pairs are the ones
// DualSoftmaxProbabilities + the official mask selects (same equality semantics, ties included),
// in the same order; scores agree to float32 rounding.
Matches DualSoftmaxMatch(const at::Tensor& desc_a, const at::Tensor& desc_b,
                         const DualSoftmaxOptions& options = {});

// The official selection applied to a given P (B, N, M): reference for DualSoftmaxMatch.
Matches SelectMutualMaxima(const at::Tensor& P, double threshold);

// Mutual nearest neighbours: (i, j) with j = argmax_j S_ij and i = argmax_i S_ij.
Matches MutualNearestNeighbours(const at::Tensor& desc_a, const at::Tensor& desc_b,
                                const MutualNnOptions& options = {});

// Keypoints of the matched pairs, as DualSoftMaxMatcher.match returns them:
// matches_a = keypoints_a[batch, i], matches_b = keypoints_b[batch, j], each (K, 2).
struct MatchedKeypoints {
  at::Tensor matches_a;
  at::Tensor matches_b;
  at::Tensor batch_ids;  // (K,) int64
};
MatchedKeypoints GatherMatchedKeypoints(const at::Tensor& keypoints_a,
                                        const at::Tensor& keypoints_b, const Matches& matches);

}  // namespace rim::match
