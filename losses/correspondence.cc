#include "losses/correspondence.h"

#include <torch/torch.h>

#include "data/core/check.h"

namespace rim::losses {

void DualSoftmaxLossOptions::Check() const {
  RIM_CHECK_GT(inv_temperature, 0) << "dual-softmax inverse temperature must be positive";
}

at::Tensor DualLogSoftmax(const at::Tensor& desc_a, const at::Tensor& desc_b,
                          const DualSoftmaxLossOptions& o) {
  o.Check();
  RIM_CHECK(desc_a.dim() == 2 && desc_b.dim() == 2 && desc_a.size(1) == desc_b.size(1))
      << "descriptor sets must be (N, C) and (M, C), got " << desc_a.sizes() << " and "
      << desc_b.sizes();
  RIM_CHECK(desc_a.size(0) > 0 && desc_b.size(0) > 0) << "descriptor sets must not be empty";
  at::Tensor a = desc_a, b = desc_b;
  if (o.normalize) {
    a = a / a.norm(2, -1, true);
    b = b / b.norm(2, -1, true);
  }
  const at::Tensor corr = torch::matmul(a, b.t()) * o.inv_temperature;
  return torch::log_softmax(corr, 0) + torch::log_softmax(corr, 1);
}

at::Tensor DualSoftmaxCorrespondenceLoss(const at::Tensor& desc_a, const at::Tensor& desc_b,
                                         const at::Tensor& matches,
                                         const DualSoftmaxLossOptions& o) {
  RIM_CHECK(matches.dim() == 2 && matches.size(1) == 2 && matches.size(0) > 0)
      << "matches must be (K, 2) with K > 0, got " << matches.sizes();
  RIM_CHECK_EQ(matches.scalar_type(), torch::kLong) << "matches must be int64";
  RIM_CHECK(matches.select(1, 0).max().item<int64_t>() < desc_a.size(0) &&
            matches.select(1, 1).max().item<int64_t>() < desc_b.size(0) &&
            matches.min().item<int64_t>() >= 0)
      << "match indices out of range for " << desc_a.size(0) << " x " << desc_b.size(0)
      << " keypoints";
  const at::Tensor log_p = DualLogSoftmax(desc_a, desc_b, o);
  const at::Tensor m = matches.to(log_p.device());
  return -log_p.index({m.select(1, 0), m.select(1, 1)}).mean();
}

at::Tensor KeypointLikelihoodLoss(const at::Tensor& logits, const at::Tensor& targets) {
  RIM_CHECK(logits.dim() >= 2 && logits.numel() == logits.size(-1) * logits.size(-2))
      << "keypoint logits must be one (H, W) map, got " << logits.sizes();
  RIM_CHECK(targets.dim() == 1 && targets.size(0) > 0 && targets.scalar_type() == torch::kLong)
      << "targets must be (K,) int64 with K > 0, got " << targets.sizes();
  const at::Tensor flat = logits.reshape({-1}).to(torch::kFloat);
  RIM_CHECK(targets.min().item<int64_t>() >= 0 && targets.max().item<int64_t>() < flat.size(0))
      << "target pixel index out of range for " << flat.size(0) << " pixels";
  const at::Tensor log_p = torch::log_softmax(flat, 0);
  return -log_p.index({targets.to(log_p.device())}).mean();
}

}  // namespace rim::losses
