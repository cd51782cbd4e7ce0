#include "losses/local_distill.h"

#include <torch/torch.h>

#include <cmath>

#include "data/core/check.h"

namespace rim::losses {

void LocalDistillOptions::Check() const {
  RIM_CHECK(lambda_mse >= 0 && lambda_cos >= 0 && lambda_sgn >= 0)
      << "local distillation weights must be >= 0, got (" << lambda_mse << ", " << lambda_cos
      << ", " << lambda_sgn << ")";
  RIM_CHECK(hard_fraction >= 0 && hard_fraction <= 1)
      << "hard_fraction must be in [0, 1], got " << hard_fraction;
  RIM_CHECK_GE(hard_weight, 1) << "hard_weight must be >= 1";
}

at::Tensor ChannelNormalize(const at::Tensor& map) {
  RIM_CHECK_EQ(map.dim(), 4) << "channel normalisation expects (B, C, H, W), got " << map.sizes();
  return map / map.norm(2, 1, /*keepdim=*/true).clamp_min(1e-8);
}

at::Tensor HardPixelWeights(const at::Tensor& pixel_loss, double hard_fraction,
                            double hard_weight) {
  RIM_CHECK_EQ(pixel_loss.dim(), 3)
      << "per-pixel loss must be (B, H, W), got " << pixel_loss.sizes();
  RIM_CHECK(hard_fraction >= 0 && hard_fraction <= 1 && hard_weight >= 1)
      << "hard-pixel weights need hard_fraction in [0, 1] and hard_weight >= 1";
  const int64_t b = pixel_loss.size(0), n = pixel_loss.size(1) * pixel_loss.size(2);
  const int64_t k = std::min<int64_t>(n, int64_t(std::ceil(hard_fraction * double(n) - 1e-9)));
  at::Tensor flat = pixel_loss.detach().reshape({b, n});
  at::Tensor raw = torch::ones_like(flat);
  if (k > 0 && hard_weight != 1.0) {
    at::Tensor idx = std::get<1>(flat.topk(k, /*dim=*/1, /*largest=*/true, /*sorted=*/false));
    raw.scatter_(1, idx, hard_weight);
  }
  return (raw / raw.mean(1, /*keepdim=*/true)).reshape(pixel_loss.sizes());
}

LocalDistillTerms LocalDistillationTerms(const at::Tensor& student, const at::Tensor& teacher,
                                         const LocalDistillOptions& o) {
  o.Check();
  RIM_CHECK(student.dim() == 4 && student.sizes() == teacher.sizes())
      << "distillation maps must both be (B, C, H, W) of one shape, got student " << student.sizes()
      << " and teacher " << teacher.sizes();
  const at::Tensor s = ChannelNormalize(student.to(torch::kFloat));
  const at::Tensor t = ChannelNormalize(teacher.detach().to(torch::kFloat));
  LocalDistillTerms out;
  const at::Tensor prod = s * t;
  out.mse = (s - t).pow(2).sum(1);
  out.cos = 1.0 - prod.sum(1);
  out.sgn = torch::relu(-prod).sum(1);
  out.pixel_loss = o.lambda_mse * out.mse + o.lambda_cos * out.cos + o.lambda_sgn * out.sgn;
  out.weight = HardPixelWeights(out.pixel_loss, o.hard_fraction, o.hard_weight);
  out.loss = (out.weight * out.pixel_loss).mean();
  return out;
}

at::Tensor LocalDistillationLoss(const at::Tensor& student, const at::Tensor& teacher,
                                 const LocalDistillOptions& options) {
  return LocalDistillationTerms(student, teacher, options).loss;
}

}  // namespace rim::losses
