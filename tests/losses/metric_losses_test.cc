#include "losses/metric_losses.h"

#include <gtest/gtest.h>
#include <torch/torch.h>

#include <cmath>

#include "data/core/check.h"
#include "tests/test_util.h"

namespace rim::losses {
namespace {

at::Tensor Unit(std::vector<float> v) {
  at::Tensor t = torch::tensor(v).reshape({-1, 2});
  return t / t.norm(2, 1, true);
}

TEST(MultiSimilarity, MinerKeepsOnlyHardPairsByHand) {
  // Four unit vectors at angles 0, 10, 90, 20 degrees; labels {0, 0, 1, 1}.
  auto deg = [](double d) {
    return std::vector<float>{float(std::cos(d * M_PI / 180)), float(std::sin(d * M_PI / 180))};
  };
  std::vector<float> v;
  for (double d : {0.0, 10.0, 90.0, 20.0}) {
    auto e = deg(d);
    v.insert(v.end(), e.begin(), e.end());
  }
  at::Tensor x = torch::tensor(v).reshape({4, 2});
  at::Tensor labels = torch::tensor(std::vector<int64_t>{0, 0, 1, 1});
  MinedPairs m = MineMultiSimilarity(x, labels, 0.1);
  // Anchor 0: positive 1 (cos 10° = 0.985); hardest negative is 3 (cos 20° = 0.940):
  // keep positive since 0.985 - 0.1 < 0.940; negatives k with S + 0.1 > 0.985: only 3 (1.040).
  // Anchor 1: positive 0 (0.985) kept (0.885 < cos 10° = 0.985 of negative 3); negative 3 kept.
  // Anchor 2: positive 3 (cos 70° = 0.342); negatives 0 (0.0), 1 (0.174): 0.342 - 0.1 = 0.242
  // is not below 0.174, so no positive; negatives with S + 0.1 > 0.342: none (0.274 max).
  // Anchor 3: positive 2 (0.342); negatives 0 (0.940), 1 (0.985): positive kept; both negatives
  // kept, listed by ascending similarity (0 then 1).
  EXPECT_EQ(m.a1.sizes(), (std::vector<int64_t>{3}));
  EXPECT_TRUE(at::equal(m.a1, torch::tensor(std::vector<int64_t>{0, 1, 3})));
  EXPECT_TRUE(at::equal(m.p, torch::tensor(std::vector<int64_t>{1, 0, 2})));
  EXPECT_TRUE(at::equal(m.a2, torch::tensor(std::vector<int64_t>{0, 1, 3, 3})));
  EXPECT_TRUE(at::equal(m.n, torch::tensor(std::vector<int64_t>{3, 3, 0, 1})));

  MultiSimilarityOptions opt;
  at::Tensor loss = MultiSimilarityLoss(x, m, opt);
  auto c = [](double d) { return std::cos(d * M_PI / 180); };
  double l0 = std::log1p(std::exp(-c(10))) + std::log1p(std::exp(50 * c(20))) / 50;
  double l1 = std::log1p(std::exp(-c(10))) + std::log1p(std::exp(50 * c(10))) / 50;
  double l2 = 0.0;  // no mined pair, but it still counts in the mean
  double l3 =
      std::log1p(std::exp(-c(70))) + std::log1p(std::exp(50 * c(20)) + std::exp(50 * c(10))) / 50;
  EXPECT_NEAR(loss.item<double>(), (l0 + l1 + l2 + l3) / 4, 1e-5);
}

TEST(MultiSimilarity, AnchorWithoutPairsContributesZeroButCounts) {
  at::Tensor x = Unit({1, 0, 0, 1});
  at::Tensor labels = torch::tensor(std::vector<int64_t>{0, 1});  // no positives at all
  MinedPairs m = MineMultiSimilarity(x, labels);
  EXPECT_EQ(m.a1.numel(), 0);
  EXPECT_EQ(m.a2.numel(), 0);
  EXPECT_EQ(MultiSimilarityLoss(x, m).item<double>(), 0.0);
}

TEST(MultiSimilarity, GradientMatchesFiniteDifferences) {
  at::Tensor x = torch::randn({8, 5}, torch::kDouble);
  at::Tensor labels = torch::tensor(std::vector<int64_t>{0, 0, 1, 1, 2, 2, 3, 3});
  MinedPairs m = MineMultiSimilarity(x, labels, 1.0);
  MultiSimilarityOptions opt;
  opt.beta = 5.0;
  at::Tensor xv = x.clone().requires_grad_(true);
  MultiSimilarityLoss(xv, m, opt).backward();
  const double h = 1e-6;
  for (int i = 0; i < 8; ++i) {
    for (int j = 0; j < 5; ++j) {
      at::Tensor xp = x.clone(), xm = x.clone();
      xp[i][j] += h;
      xm[i][j] -= h;
      double num =
          (MultiSimilarityLoss(xp, m, opt) - MultiSimilarityLoss(xm, m, opt)).item<double>() /
          (2 * h);
      EXPECT_NEAR(xv.grad()[i][j].item<double>(), num, 1e-6);
    }
  }
}

TEST(Triplet, HandComputedHinge) {
  at::Tensor a = torch::tensor({{0.0, 0.0}, {0.0, 0.0}}, torch::kDouble);
  at::Tensor p = torch::tensor({{3.0, 4.0}, {1.0, 0.0}}, torch::kDouble);
  at::Tensor n = torch::tensor({{6.0, 8.0}, {0.0, 1.0}}, torch::kDouble);
  // eps = 0: d(a,p) = 5, d(a,n) = 10 -> max(5 - 10 + 0.3, 0) = 0; second: 1 - 1 + 0.3 = 0.3.
  EXPECT_NEAR(TripletMarginLoss(a, p, n, 0.3, 0.0).item<double>(), 0.15, 1e-12);
  EXPECT_THROW(TripletMarginLoss(a, p.narrow(0, 0, 1), n), rim::Error);
}

TEST(SelfDistillation, MeanSquaredDistanceTimesLambda) {
  at::Tensor v = torch::tensor({{1.0, 0.0}, {0.0, 1.0}}, torch::kDouble).requires_grad_(true);
  at::Tensor v0 = torch::tensor({{0.0, 0.0}, {0.0, 3.0}}, torch::kDouble);
  at::Tensor l = DescriptorSelfDistillation(v, v0, 0.5);
  EXPECT_NEAR(l.item<double>(), 0.5 * (1.0 + 4.0) / 2, 1e-12);
  l.backward();
  // d/dv = lambda * 2 (v - v0) / B
  EXPECT_TRUE(torch::allclose(v.grad(), torch::tensor({{0.5, 0.0}, {0.0, -1.0}}, torch::kDouble)));
}

// CUDA variant: Stage 1's and Stage 2's losses on a GPU equal the CPU's, gradients included.
// Skips without a CUDA device.
TEST(MetricLosses, CudaEqualsCpu) {
  if (!torch::cuda::is_available()) GTEST_SKIP() << "no CUDA device: CUDA variant skipped";
  torch::manual_seed(5);
  const at::Tensor v = torch::nn::functional::normalize(
      torch::randn({16, 32}), torch::nn::functional::NormalizeFuncOptions().dim(1));
  const at::Tensor v0 = torch::nn::functional::normalize(
      v + 0.1 * torch::randn({16, 32}), torch::nn::functional::NormalizeFuncOptions().dim(1));
  const at::Tensor labels = torch::arange(4).repeat_interleave(4);
  auto run = [&](const torch::Device& d) {
    at::Tensor x = v.to(d).detach().requires_grad_(true);
    at::Tensor loss = MultiSimilarityLossWithMiner(x, labels.to(d)) +
                      DescriptorSelfDistillation(x, v0.to(d), 0.5) +
                      TripletMarginLoss(x.slice(0, 0, 4), x.slice(0, 4, 8), x.slice(0, 8, 12));
    loss.backward();
    return std::make_pair(loss.detach().cpu(), x.grad().cpu());
  };
  const auto [cpu_loss, cpu_grad] = run(torch::Device(torch::kCPU));
  const auto [cuda_loss, cuda_grad] = run(torch::Device(torch::kCUDA));
  EXPECT_TRUE(test::AllNear(cuda_loss, cpu_loss, 1e-5, 1e-5));
  EXPECT_TRUE(test::AllNear(cuda_grad, cpu_grad, 1e-5, 1e-5));
  EXPECT_GT(cpu_loss.item<double>(), 0);
}

}  // namespace
}  // namespace rim::losses
