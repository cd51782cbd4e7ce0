// Metric-learning losses of the retriever adaptation (RIM paper, Section 3.3, Eq. (3)).
//
// * Multi-similarity loss with its miner, exactly as SALAD trains with it
//   (pytorch-metric-learning MultiSimilarityMiner(epsilon=0.1) + MultiSimilarityLoss(alpha=1,
//   beta=50, base=0), both on cosine similarity of L2-normalised embeddings):
//     miner: S = n(x) n(x)^T with n = L2 normalisation. For anchor i, a positive j (same label,
//            j != i) is kept when S_ij - eps < max_k S_ik over its negatives k; a negative k is
//            kept when S_ik + eps > min_j S_ij over its positives. Pairs are listed anchor by
//            anchor, each anchor's pairs by ascending similarity.
//     loss:  per anchor i, log(1 + sum_pos exp(-alpha (S_ij - base))) / alpha
//                       + log(1 + sum_neg exp( beta (S_ik - base))) / beta,
//            0 for an anchor without mined pairs; the mean over ALL B anchors. The gradient flows
//            through the L2 normalisation (as pml's DotProductSimilarity does).
// * Triplet margin loss (torch.nn.TripletMarginLoss, p = 2): d(x, y) = ||x - y + eps||_2,
//   mean over triplets of max(d(a, p) - d(a, n) + margin, 0); paper margin 0.3 (Stage 2).
// * Descriptor self-distillation of Stage 1: lambda_d * mean_b ||v_theta(I_b) - v_theta0(I_b)||^2
//   against the frozen initial model's descriptors (paper lambda_d = 0.5).
#pragma once

#include <ATen/core/Tensor.h>

namespace rim::losses {

struct MultiSimilarityOptions {
  double alpha = 1.0;          // weight of positive pairs (pml alpha)
  double beta = 50.0;          // weight of negative pairs (pml beta)
  double base = 0.0;           // similarity offset lambda (pml base)
  double miner_epsilon = 0.1;  // hard-pair margin of the miner (SALAD: 0.1)
  void Check() const;
};

// Index pairs selected by the miner (int64 vectors): positives (a1[i], p[i]), negatives (a2, n).
struct MinedPairs {
  at::Tensor a1, p, a2, n;
};

// embeddings (B, D) float, labels (B) int64. No gradient flows through mining.
MinedPairs MineMultiSimilarity(const at::Tensor& embeddings, const at::Tensor& labels,
                               double epsilon = 0.1);

// Loss on the given pairs (a 0-d tensor). Differentiable w.r.t. embeddings.
at::Tensor MultiSimilarityLoss(const at::Tensor& embeddings, const MinedPairs& pairs,
                               const MultiSimilarityOptions& options = {});

// Mines, then computes the loss: what one Stage-1 step does.
at::Tensor MultiSimilarityLossWithMiner(const at::Tensor& embeddings, const at::Tensor& labels,
                                        const MultiSimilarityOptions& options = {},
                                        MinedPairs* mined = nullptr);

// anchor, positive, negative: (N, D). Returns the mean hinge (0-d).
at::Tensor TripletMarginLoss(const at::Tensor& anchor, const at::Tensor& positive,
                             const at::Tensor& negative, double margin = 0.3, double eps = 1e-6);

// lambda * mean over the batch of the squared L2 distance between descriptors (B, D).
// `reference` is treated as a constant (no gradient).
at::Tensor DescriptorSelfDistillation(const at::Tensor& descriptors, const at::Tensor& reference,
                                      double lambda = 0.5);

}  // namespace rim::losses
