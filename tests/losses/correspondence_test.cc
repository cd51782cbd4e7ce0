// The teacher's losses against hand computations: dual-softmax correspondence loss (DeDoDe's
// descriptor objective) and the keypoint likelihood loss (its detector objective).
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <cmath>

#include "data/core/check.h"
#include "losses/correspondence.h"

namespace rim::losses {
namespace {

TEST(DualSoftmaxCorrespondenceLoss, MatchesHandComputation) {
  // A = [(1, 0), (0, 1)], B = [(2, 0), (0.6, 0.8)] (B0 not unit: normalisation divides it by 2).
  const at::Tensor a = torch::tensor({1.0f, 0.0f, 0.0f, 1.0f}).reshape({2, 2});
  const at::Tensor b = torch::tensor({2.0f, 0.0f, 0.6f, 0.8f}).reshape({2, 2});
  DualSoftmaxLossOptions o;
  o.inv_temperature = 2.0;
  // corr = 2 * n(A) n(B)^T = [[2, 1.2], [0, 1.6]].
  auto lse2 = [](double x, double y) { return std::log(std::exp(x) + std::exp(y)); };
  const double log_p00 = (2 - lse2(2, 0)) + (2 - lse2(2, 1.2));
  const double log_p11 = (1.6 - lse2(1.2, 1.6)) + (1.6 - lse2(0, 1.6));
  const double log_p01 = (1.2 - lse2(1.2, 1.6)) + (1.2 - lse2(2, 1.2));
  const at::Tensor both = torch::tensor({0, 0, 1, 1}, torch::kLong).reshape({2, 2});
  EXPECT_NEAR(DualSoftmaxCorrespondenceLoss(a, b, both, o).item<double>(), -(log_p00 + log_p11) / 2,
              1e-6);
  const at::Tensor one = torch::tensor({0, 1}, torch::kLong).reshape({1, 2});
  EXPECT_NEAR(DualSoftmaxCorrespondenceLoss(a, b, one, o).item<double>(), -log_p01, 1e-6);
  const at::Tensor log_p = DualLogSoftmax(a, b, o);
  EXPECT_NEAR(log_p[1][1].item<double>(), log_p11, 1e-6);

  // Without normalisation B0 = (2, 0) counts twice: corr = [[4, 1.2], [0, 1.6]].
  o.normalize = false;
  const double u00 = (4 - lse2(4, 0)) + (4 - lse2(4, 1.2));
  EXPECT_NEAR(
      DualSoftmaxCorrespondenceLoss(a, b, torch::tensor({0, 0}, torch::kLong).reshape({1, 2}), o)
          .item<double>(),
      -u00, 1e-6);
}

TEST(DualSoftmaxCorrespondenceLoss, GradientPullsMatchesTogether) {
  torch::manual_seed(0);
  at::Tensor a = torch::randn({6, 8}).requires_grad_(true);
  const at::Tensor b = torch::randn({5, 8});
  const at::Tensor m = torch::tensor({0, 0, 1, 2, 3, 4}, torch::kLong).reshape({3, 2});
  const at::Tensor l = DualSoftmaxCorrespondenceLoss(a, b, m);
  l.backward();
  EXPECT_TRUE(torch::isfinite(a.grad()).all().item<bool>());
  // One gradient step lowers the loss.
  const at::Tensor a2 = (a - 0.05 * a.grad()).detach();
  EXPECT_LT(DualSoftmaxCorrespondenceLoss(a2, b, m).item<double>(), l.item<double>());
}

TEST(DualSoftmaxCorrespondenceLoss, RejectsBadInput) {
  const at::Tensor a = torch::randn({3, 4}), b = torch::randn({2, 4});
  EXPECT_THROW(
      DualSoftmaxCorrespondenceLoss(a, b, torch::tensor({0, 2}, torch::kLong).reshape({1, 2})),
      Error);
  EXPECT_THROW(DualSoftmaxCorrespondenceLoss(a, b, torch::zeros({0, 2}, torch::kLong)), Error);
  EXPECT_THROW(
      DualSoftmaxCorrespondenceLoss(a, torch::randn({2, 5}), torch::zeros({1, 2}, torch::kLong)),
      Error);
  DualSoftmaxLossOptions o;
  o.inv_temperature = 0;
  EXPECT_THROW(DualLogSoftmax(a, b, o), Error);
}

TEST(KeypointLikelihoodLoss, MatchesHandComputation) {
  // logits [[0, 1], [2, 3]]; targets pixels 3 and 0: loss = lse - (3 + 0) / 2.
  const at::Tensor logits = torch::tensor({0.0f, 1.0f, 2.0f, 3.0f}).reshape({1, 1, 2, 2});
  const double lse = std::log(1 + std::exp(1.0) + std::exp(2.0) + std::exp(3.0));
  EXPECT_NEAR(KeypointLikelihoodLoss(logits, torch::tensor({3, 0}, torch::kLong)).item<double>(),
              lse - 1.5, 1e-6);
  EXPECT_THROW(KeypointLikelihoodLoss(logits, torch::tensor({4}, torch::kLong)), Error);
  EXPECT_THROW(KeypointLikelihoodLoss(torch::zeros({2, 1, 2, 2}), torch::tensor({0}, torch::kLong)),
               Error);
}

}  // namespace
}  // namespace rim::losses
