#include "losses/local_distill.h"

#include <gtest/gtest.h>
#include <torch/torch.h>

#include <algorithm>
#include <cmath>

#include "data/core/check.h"

namespace rim::losses {
namespace {

// Two pixels, two channels (B = 1, C = 2, H = 1, W = 2), laid out as (B, C, H, W).
//   pixel 0: S = (3, 4) -> (0.6, 0.8), T = (2, 0) -> (1, 0)
//   pixel 1: S = (1, -1) / sqrt2,       T = (1, 1) / sqrt2 (channel 1 flips sign)
at::Tensor Map(float a0, float a1, float b0, float b1) {
  return torch::tensor({a0, b0, a1, b1}).reshape({1, 2, 1, 2});
}
const at::Tensor& Student() {
  static const at::Tensor s = Map(3, 4, 1, -1);
  return s;
}
const at::Tensor& Teacher() {
  static const at::Tensor t = Map(2, 0, 1, 1);
  return t;
}

TEST(LocalDistill, EachTermMatchesAHandComputation) {
  LocalDistillOptions o;
  o.hard_fraction = 0;  // w = 1
  LocalDistillTerms r = LocalDistillationTerms(Student(), Teacher(), o);
  // mse: (0.6-1)^2 + 0.8^2 = 0.8;   (0)^2 + (-sqrt2)^2 = 2
  EXPECT_NEAR(r.mse[0][0][0].item<double>(), 0.8, 1e-6);
  EXPECT_NEAR(r.mse[0][0][1].item<double>(), 2.0, 1e-6);
  // cos: 1 - 0.6 = 0.4;   1 - (0.5 - 0.5) = 1
  EXPECT_NEAR(r.cos[0][0][0].item<double>(), 0.4, 1e-6);
  EXPECT_NEAR(r.cos[0][0][1].item<double>(), 1.0, 1e-6);
  // sgn: relu(-0.6) + relu(-0) = 0;   relu(-0.5) + relu(0.5) = 0.5
  EXPECT_NEAR(r.sgn[0][0][0].item<double>(), 0.0, 1e-7);
  EXPECT_NEAR(r.sgn[0][0][1].item<double>(), 0.5, 1e-6);
  // l = 1.0 mse + 0.5 cos + 0.1 sgn: 1.0 and 2.55; unweighted mean 1.775.
  EXPECT_NEAR(r.pixel_loss[0][0][0].item<double>(), 1.0, 1e-6);
  EXPECT_NEAR(r.pixel_loss[0][0][1].item<double>(), 2.55, 1e-6);
  EXPECT_NEAR(r.loss.item<double>(), 1.775, 1e-6);
  // Each term alone.
  LocalDistillOptions only;
  only.hard_fraction = 0;
  only.lambda_cos = only.lambda_sgn = 0;
  EXPECT_NEAR(LocalDistillationLoss(Student(), Teacher(), only).item<double>(), 1.4, 1e-6);
  only.lambda_mse = 0, only.lambda_cos = 1;
  EXPECT_NEAR(LocalDistillationLoss(Student(), Teacher(), only).item<double>(), 0.7, 1e-6);
  only.lambda_cos = 0, only.lambda_sgn = 1;
  EXPECT_NEAR(LocalDistillationLoss(Student(), Teacher(), only).item<double>(), 0.25, 1e-6);
}

TEST(LocalDistill, PaperWeightingUpWeightsTheHardPixel) {
  // Paper defaults: k = ceil(0.2 * 2) = 1 hard pixel (pixel 1, l = 2.55): raw weights (1, 2),
  // normalised (2/3, 4/3); loss = (2/3 * 1.0 + 4/3 * 2.55) / 2 = 2.033333.
  LocalDistillTerms r = LocalDistillationTerms(Student(), Teacher());
  EXPECT_NEAR(r.weight[0][0][0].item<double>(), 2.0 / 3, 1e-6);
  EXPECT_NEAR(r.weight[0][0][1].item<double>(), 4.0 / 3, 1e-6);
  EXPECT_NEAR(r.loss.item<double>(), (2.0 / 3 * 1.0 + 4.0 / 3 * 2.55) / 2, 1e-6);
}

TEST(LocalDistill, HardPixelWeightRule) {
  // Two images of 10 pixels each with distinct losses: the 2 largest per image (20 %) weigh
  // 2 / 1.2, the others 1 / 1.2, each image's weights average 1.
  at::Tensor l = torch::tensor({0.1f, 0.9f, 0.3f, 0.2f, 0.0f, 0.5f, 0.4f, 0.8f, 0.6f, 0.7f,
                                5.0f, 1.0f, 2.0f, 3.0f, 4.0f, 6.0f, 7.0f, 8.0f, 9.0f, 0.5f})
                     .reshape({2, 2, 5});
  at::Tensor w = HardPixelWeights(l, 0.2, 2.0).reshape({2, 10});
  const std::vector<std::vector<int>> hard = {{1, 7}, {7, 8}};
  for (int b = 0; b < 2; ++b) {
    EXPECT_NEAR(w[b].mean().item<double>(), 1.0, 1e-6);
    for (int i = 0; i < 10; ++i) {
      const bool is_hard = std::count(hard[b].begin(), hard[b].end(), i) > 0;
      EXPECT_NEAR(w[b][i].item<double>(), is_hard ? 2.0 / 1.2 : 1.0 / 1.2, 1e-6) << b << "," << i;
    }
  }
  // ceil: 3 pixels of 10 at 25 %; no up-weighting at fraction 0 or weight 1; all pixels at 1.
  at::Tensor w3 = HardPixelWeights(l, 0.25, 3.0).reshape({2, 10});
  EXPECT_NEAR(w3[0][1].item<double>(), 3.0 / 1.6, 1e-6);  // mean raw = (3*3 + 7) / 10 = 1.6
  EXPECT_NEAR(w3[0][0].item<double>(), 1.0 / 1.6, 1e-6);
  EXPECT_TRUE(torch::allclose(HardPixelWeights(l, 0.0, 2.0), torch::ones_like(l)));
  EXPECT_TRUE(torch::allclose(HardPixelWeights(l, 0.2, 1.0), torch::ones_like(l)));
  EXPECT_TRUE(torch::allclose(HardPixelWeights(l, 1.0, 5.0), torch::ones_like(l)));
  EXPECT_THROW(HardPixelWeights(l, 1.5, 2.0), rim::Error);
  EXPECT_THROW(HardPixelWeights(l, 0.2, 0.5), rim::Error);
}

TEST(LocalDistill, GradientReachesOnlyTheStudentAndNotThroughTheWeights) {
  torch::manual_seed(0);
  at::Tensor s = torch::randn({2, 8, 3, 4}).requires_grad_(true);
  at::Tensor t = torch::randn({2, 8, 3, 4}).requires_grad_(true);
  LocalDistillTerms r = LocalDistillationTerms(s, t);
  r.loss.backward();
  EXPECT_FALSE(t.grad().defined() && t.grad().abs().sum().item<double>() > 0);
  EXPECT_FALSE(r.weight.requires_grad());
  // Same gradient as the loss with the weights taken as constants.
  at::Tensor s2 = s.detach().clone().requires_grad_(true);
  LocalDistillOptions o;
  o.hard_fraction = 0;
  LocalDistillTerms plain = LocalDistillationTerms(s2, t.detach(), o);
  (r.weight * plain.pixel_loss).mean().backward();
  EXPECT_TRUE(torch::allclose(s.grad(), s2.grad(), 1e-5, 1e-6));
  // Identical maps (up to scale) give zero loss; scale does not matter (channel-normalised).
  EXPECT_NEAR(LocalDistillationLoss(3 * t.detach(), t.detach()).item<double>(), 0.0, 1e-6);
}

TEST(LocalDistill, RejectsBadShapesAndOptions) {
  EXPECT_THROW(LocalDistillationLoss(torch::zeros({1, 2, 3, 3}), torch::zeros({1, 2, 3, 4})),
               rim::Error);
  LocalDistillOptions o;
  o.lambda_cos = -1;
  EXPECT_THROW(o.Check(), rim::Error);
}

}  // namespace
}  // namespace rim::losses
