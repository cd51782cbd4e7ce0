#include "losses/metric_losses.h"

#include <torch/torch.h>

#include <limits>

#include "data/core/check.h"

namespace rim::losses {
namespace {

at::Tensor Normalized(const at::Tensor& x) {
  return torch::nn::functional::normalize(
      x, torch::nn::functional::NormalizeFuncOptions().p(2).dim(1));
}

void CheckEmbeddings(const at::Tensor& embeddings, const char* what) {
  RIM_CHECK_EQ(embeddings.dim(), 2) << what << " must be (B, D), got " << embeddings.sizes();
  RIM_CHECK(at::isFloatingType(embeddings.scalar_type()))
      << what << " must be floating point, got " << embeddings.scalar_type();
}

// log(1 + sum_{mask} exp(x)) per row, 0 for rows whose mask is empty (pml's logsumexp with
// add_one=True and keep_mask).
at::Tensor LogOnePlusSumExp(const at::Tensor& x, const at::Tensor& mask) {
  const double neg_inf = -std::numeric_limits<double>::infinity();
  at::Tensor masked = x.masked_fill(mask.logical_not(), neg_inf);
  at::Tensor with_one = torch::cat({masked, torch::zeros({x.size(0), 1}, x.options())}, 1);
  at::Tensor out = torch::logsumexp(with_one, 1);
  return out.masked_fill(mask.any(1).logical_not(), 0.0);
}

}  // namespace

void MultiSimilarityOptions::Check() const {
  RIM_CHECK_GT(alpha, 0) << "multi-similarity alpha must be positive";
  RIM_CHECK_GT(beta, 0) << "multi-similarity beta must be positive";
  RIM_CHECK_GE(miner_epsilon, 0) << "miner epsilon must be non-negative";
}

MinedPairs MineMultiSimilarity(const at::Tensor& embeddings, const at::Tensor& labels,
                               double epsilon) {
  CheckEmbeddings(embeddings, "embeddings");
  RIM_CHECK(labels.dim() == 1 && labels.size(0) == embeddings.size(0))
      << "labels must be (B) with B = " << embeddings.size(0) << ", got " << labels.sizes();
  torch::NoGradGuard no_grad;
  const int64_t b = embeddings.size(0);
  at::Tensor x = Normalized(embeddings.detach());
  at::Tensor sim = x.matmul(x.t());
  at::Tensor lab = labels.to(embeddings.device());
  at::Tensor same = lab.unsqueeze(1).eq(lab.unsqueeze(0));
  at::Tensor eye = torch::eye(b, same.options());
  at::Tensor pos_mask = same.logical_and(eye.logical_not());
  at::Tensor neg_mask = same.logical_not();
  const double inf = std::numeric_limits<double>::infinity();
  // Positives sorted ascending with everything else pushed to +inf; negatives with everything
  // else at -inf (so the last column is the hardest negative).
  auto [pos_sorted, pos_idx] = torch::sort(sim.masked_fill(pos_mask.logical_not(), inf), 1);
  auto [neg_sorted, neg_idx] = torch::sort(sim.masked_fill(neg_mask.logical_not(), -inf), 1);
  at::Tensor hardest_neg = neg_sorted.select(1, b - 1).unsqueeze(1);
  at::Tensor easiest_pos = pos_sorted.select(1, 0).unsqueeze(1);
  at::Tensor keep_pos = (pos_sorted - epsilon).lt(hardest_neg);
  at::Tensor keep_neg = (neg_sorted + epsilon).gt(easiest_pos);
  MinedPairs out;
  at::Tensor kp = keep_pos.nonzero();
  at::Tensor kn = keep_neg.nonzero();
  out.a1 = kp.select(1, 0).contiguous();
  out.p = pos_idx.index({out.a1, kp.select(1, 1)}).contiguous();
  out.a2 = kn.select(1, 0).contiguous();
  out.n = neg_idx.index({out.a2, kn.select(1, 1)}).contiguous();
  return out;
}

at::Tensor MultiSimilarityLoss(const at::Tensor& embeddings, const MinedPairs& pairs,
                               const MultiSimilarityOptions& options) {
  options.Check();
  CheckEmbeddings(embeddings, "embeddings");
  const int64_t b = embeddings.size(0);
  at::Tensor x = Normalized(embeddings);
  at::Tensor sim = x.matmul(x.t());
  auto mask_from = [&](const at::Tensor& rows, const at::Tensor& cols) {
    at::Tensor m = torch::zeros({b, b}, embeddings.options().dtype(torch::kBool));
    if (rows.numel() > 0) {
      m.index_put_({rows.to(m.device()), cols.to(m.device())}, torch::ones({1}, m.options()));
    }
    return m;
  };
  at::Tensor pos_mask = mask_from(pairs.a1, pairs.p);
  at::Tensor neg_mask = mask_from(pairs.a2, pairs.n);
  at::Tensor pos =
      LogOnePlusSumExp(-options.alpha * (sim - options.base), pos_mask) / options.alpha;
  at::Tensor neg = LogOnePlusSumExp(options.beta * (sim - options.base), neg_mask) / options.beta;
  return (pos + neg).mean();
}

at::Tensor MultiSimilarityLossWithMiner(const at::Tensor& embeddings, const at::Tensor& labels,
                                        const MultiSimilarityOptions& options, MinedPairs* mined) {
  MinedPairs pairs = MineMultiSimilarity(embeddings, labels, options.miner_epsilon);
  at::Tensor loss = MultiSimilarityLoss(embeddings, pairs, options);
  if (mined) *mined = std::move(pairs);
  return loss;
}

at::Tensor TripletMarginLoss(const at::Tensor& anchor, const at::Tensor& positive,
                             const at::Tensor& negative, double margin, double eps) {
  CheckEmbeddings(anchor, "anchor");
  RIM_CHECK(positive.sizes() == anchor.sizes() && negative.sizes() == anchor.sizes())
      << "triplet shapes differ: anchor " << anchor.sizes() << ", positive " << positive.sizes()
      << ", negative " << negative.sizes();
  RIM_CHECK_GE(margin, 0) << "triplet margin must be non-negative";
  at::Tensor d_ap = (anchor - positive + eps).norm(2, 1);
  at::Tensor d_an = (anchor - negative + eps).norm(2, 1);
  return torch::clamp_min(d_ap - d_an + margin, 0.0).mean();
}

at::Tensor DescriptorSelfDistillation(const at::Tensor& descriptors, const at::Tensor& reference,
                                      double lambda) {
  CheckEmbeddings(descriptors, "descriptors");
  RIM_CHECK_EQ(reference.sizes(), descriptors.sizes())
      << "self-distillation reference has shape " << reference.sizes() << ", descriptors "
      << descriptors.sizes();
  RIM_CHECK_GE(lambda, 0) << "self-distillation weight must be non-negative";
  return lambda * (descriptors - reference.detach()).pow(2).sum(1).mean();
}

}  // namespace rim::losses
