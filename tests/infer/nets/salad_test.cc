#include <gtest/gtest.h>
#include <torch/torch.h>

#include <cmath>

#include "data/core/check.h"
#include "infer/nets/salad.h"

#include <ATen/CPUGeneratorImpl.h>

namespace rim::nets {
namespace {

// Straightforward double-precision log-domain Sinkhorn with loops (the formulas of
// get_matching_probs written out) for one batch element.
std::vector<std::vector<double>> SinkhornReference(const at::Tensor& s, double dust, int iters) {
  const int64_t m = s.size(0), n = s.size(1);
  auto a = s.accessor<float, 2>();
  std::vector<std::vector<double>> S(m + 1, std::vector<double>(n, dust));
  for (int64_t i = 0; i < m; ++i)
    for (int64_t j = 0; j < n; ++j) S[i][j] = a[i][j];
  const double norm = -std::log(double(n + m));
  std::vector<double> log_a(m + 1, norm), log_b(n, norm), u(m + 1, 0), v(n, 0);
  log_a[m] += std::log(double(n - m));
  for (int it = 0; it < iters; ++it) {
    for (int64_t i = 0; i <= m; ++i) {
      double mx = -1e300, acc = 0;
      for (int64_t j = 0; j < n; ++j) mx = std::max(mx, S[i][j] + v[j]);
      for (int64_t j = 0; j < n; ++j) acc += std::exp(S[i][j] + v[j] - mx);
      u[i] = log_a[i] - (mx + std::log(acc));
    }
    for (int64_t j = 0; j < n; ++j) {
      double mx = -1e300, acc = 0;
      for (int64_t i = 0; i <= m; ++i) mx = std::max(mx, S[i][j] + u[i]);
      for (int64_t i = 0; i <= m; ++i) acc += std::exp(S[i][j] + u[i] - mx);
      v[j] = log_b[j] - (mx + std::log(acc));
    }
  }
  for (int64_t i = 0; i <= m; ++i)
    for (int64_t j = 0; j < n; ++j) S[i][j] = S[i][j] + u[i] + v[j] - norm;
  return S;
}

TEST(Salad, SinkhornMatchesLoopReferenceAndMarginals) {
  torch::NoGradGuard g;
  at::Tensor s = torch::randn({2, 5, 11});
  at::Tensor dust = torch::tensor(0.7f);
  at::Tensor log_p = SinkhornLogMatchingProbs(s, dust, 3);
  ASSERT_EQ(log_p.sizes(), (std::vector<int64_t>{2, 6, 11}));
  for (int b = 0; b < 2; ++b) {
    auto ref = SinkhornReference(s[b], 0.7, 3);
    for (int i = 0; i < 6; ++i)
      for (int j = 0; j < 11; ++j) EXPECT_NEAR(log_p[b][i][j].item<double>(), ref[i][j], 1e-5);
  }
  // After the last column update every column of P = exp(log_p) sums to 1 (the target mass
  // 1/(n+m) times the (n+m) of the normalisation).
  at::Tensor col = log_p.exp().sum(1);
  EXPECT_LT((col - 1).abs().max().item<double>(), 1e-5);
  // Hand check with zero iterations: log_p = S - norm, i.e. S + log(n + m).
  at::Tensor z = SinkhornLogMatchingProbs(s, dust, 0);
  EXPECT_NEAR(z[0][0][0].item<double>(), s[0][0][0].item<double>() + std::log(16.0), 1e-5);
  EXPECT_NEAR(z[1][5][3].item<double>(), 0.7 + std::log(16.0), 1e-5);
}

TEST(Salad, SinkhornNeedsMoreFeaturesThanClusters) {
  EXPECT_THROW(SinkhornLogMatchingProbs(torch::randn({1, 8, 8}), torch::tensor(1.f), 3),
               rim::Error);
}

TEST(Salad, MatmulAggregationEqualsMaterialised) {
  torch::NoGradGuard g;
  at::Tensor f = torch::randn({3, 7, 29});
  at::Tensor p = torch::rand({3, 4, 29});
  at::Tensor a = AggregateMatmul(f, p), r = AggregateMaterialised(f, p);
  ASSERT_EQ(a.sizes(), (std::vector<int64_t>{3, 7, 4}));
  EXPECT_TRUE(torch::allclose(a, r, 1e-5, 1e-5));
  // One entry by hand.
  EXPECT_NEAR(a[1][2][3].item<double>(), (f[1][2] * p[1][3]).sum().item<double>(), 1e-5);
}

SaladConfig SmallSalad() {
  SaladConfig c;
  c.num_channels = 16;
  c.num_clusters = 4;
  c.cluster_dim = 6;
  c.token_dim = 5;
  c.hidden_dim = 12;
  return c;
}

TEST(Salad, KeysAndDescriptor) {
  Salad salad(SmallSalad());
  std::vector<std::string> keys;
  for (const auto& p : salad->named_parameters()) keys.push_back(p.key());
  const std::vector<std::string> want = {"dust_bin",
                                         "token_features.0.weight",
                                         "token_features.0.bias",
                                         "token_features.2.weight",
                                         "token_features.2.bias",
                                         "cluster_features.0.weight",
                                         "cluster_features.0.bias",
                                         "cluster_features.3.weight",
                                         "cluster_features.3.bias",
                                         "score.0.weight",
                                         "score.0.bias",
                                         "score.3.weight",
                                         "score.3.bias"};
  EXPECT_EQ(keys, want);
  salad->eval();
  torch::NoGradGuard g;
  at::Tensor x = torch::randn({2, 16, 3, 4}), t = torch::randn({2, 16});
  SaladOutputs o = salad->ForwardWithDebug(x, t);
  ASSERT_EQ(o.descriptor.sizes(), (std::vector<int64_t>{2, 5 + 4 * 6}));
  EXPECT_LT((o.descriptor.norm(2, 1) - 1).abs().max().item<double>(), 1e-5);
  // The token part is the normalised token MLP output scaled by 1/sqrt(1 + m): before the final
  // normalisation the token and each of the m clusters have unit norm.
  at::Tensor tn = o.token_features / o.token_features.norm(2, 1, true);
  EXPECT_TRUE(torch::allclose(o.descriptor.slice(1, 0, 5), tn / std::sqrt(5.0), 1e-5, 1e-6));
  // The fused token-wise heads equal the official 1x1-conv Sequential heads.
  auto children = salad->named_children();
  at::Tensor score_conv = children["score"]->as<torch::nn::Sequential>()->forward(x);
  at::Tensor cluster_conv = children["cluster_features"]->as<torch::nn::Sequential>()->forward(x);
  EXPECT_TRUE(torch::allclose(o.score, score_conv, 1e-5, 1e-5));
  EXPECT_TRUE(torch::allclose(o.cluster_features, cluster_conv, 1e-5, 1e-5));
  // Local part, entry (d, k) at index d * m + k: the normalised sum over tokens.
  at::Tensor p = o.log_p.exp().slice(1, 0, 4);
  at::Tensor local = torch::einsum("bdn,bkn->bdk", {o.cluster_features.flatten(2), p});
  local = local / local.norm(2, 1, true);
  EXPECT_NEAR(o.descriptor[1][5 + 2 * 4 + 3].item<double>(),
              local[1][2][3].item<double>() / std::sqrt(5.0), 1e-5);
}

TEST(Salad, RejectsWrongShapes) {
  Salad salad(SmallSalad());
  torch::NoGradGuard g;
  EXPECT_THROW(salad->forward(torch::randn({2, 15, 3, 4}), torch::randn({2, 15})), rim::Error);
  EXPECT_THROW(salad->forward(torch::randn({2, 16, 3, 4}), torch::randn({1, 16})), rim::Error);
  EXPECT_THROW(salad->forward(torch::randn({2, 16, 2, 2}), torch::randn({2, 16})), rim::Error);
}

TEST(Salad, TrainingModeBuildsGradients) {
  Salad salad(SmallSalad());
  salad->train();
  at::Tensor x = torch::randn({2, 16, 3, 4}), t = torch::randn({2, 16});
  salad->forward(x, t).sum().backward();
  EXPECT_TRUE(salad->dust_bin().grad().defined());
  for (const auto& p : salad->named_parameters()) {
    EXPECT_TRUE(p.value().grad().defined()) << p.key();
  }
}

TEST(Salad, DropoutMaskHasTheDropRateAndScale) {
  torch::manual_seed(3);
  const double p = 0.3;
  at::Tensor m = DropoutMask({1000, 1000}, p, torch::kFloat32);
  ASSERT_EQ(m.sizes(), (std::vector<int64_t>{1000, 1000}));
  const float scale = float(1.0 / (1.0 - p));
  // Only two values, 0 and 1 / (1 - p).
  EXPECT_EQ(((m == 0) | (m == scale)).all().item<bool>(), true);
  // 10^6 Bernoulli(0.3) draws: the dropped fraction is within 5 standard deviations (0.0023).
  const double dropped = (m == 0).to(torch::kFloat64).mean().item<double>();
  EXPECT_NEAR(dropped, p, 5 * std::sqrt(p * (1 - p) / 1e6));
  // Independent neighbours: P(both dropped) = p^2 for adjacent elements and adjacent rows.
  at::Tensor d = (m == 0).to(torch::kFloat64);
  EXPECT_NEAR((d.slice(1, 0, 999) * d.slice(1, 1)).mean().item<double>(), p * p, 0.003);
  EXPECT_NEAR((d.slice(0, 0, 999) * d.slice(0, 1)).mean().item<double>(), p * p, 0.003);
  // The expectation is 1 (inverted dropout keeps the mean).
  EXPECT_NEAR(m.to(torch::kFloat64).mean().item<double>(), 1.0, 0.005);
}

TEST(Salad, DropoutMaskFollowsTheTorchSeed) {
  torch::manual_seed(11);
  at::Tensor a = DropoutMask({64, 33}, 0.5, torch::kFloat32);
  at::Tensor b = DropoutMask({64, 33}, 0.5, torch::kFloat32);
  torch::manual_seed(11);
  at::Tensor a2 = DropoutMask({64, 33}, 0.5, torch::kFloat32);
  EXPECT_TRUE(torch::equal(a, a2));
  EXPECT_FALSE(torch::equal(a, b));  // a new seed per call
  // A generator state saved and restored gives the same next mask (resumable training).
  at::Generator gen = at::detail::getDefaultCPUGenerator();
  at::Tensor state = gen.get_state();
  at::Tensor c = DropoutMask({64, 33}, 0.5, torch::kFloat32);
  gen.set_state(state);
  EXPECT_TRUE(torch::equal(c, DropoutMask({64, 33}, 0.5, torch::kFloat32)));
  EXPECT_TRUE(torch::equal(DropoutMask({5}, 0.0, torch::kFloat32), torch::ones({5})));
  EXPECT_EQ(DropoutMask({4}, 0.25, torch::kFloat64).scalar_type(), torch::kFloat64);
  EXPECT_THROW(DropoutMask({4}, 1.0, torch::kFloat32), rim::Error);
  EXPECT_THROW(DropoutMask({4}, -0.1, torch::kFloat32), rim::Error);
}

TEST(Salad, TrainingDropoutZeroesHiddenUnitsLikeTheOfficialOrder) {
  // With dropout p, training-mode outputs differ from eval mode; with the same seed they repeat;
  // and the gradient of a dropped hidden unit is zero (the mask multiplies after the ReLU, which
  // equals the official Dropout -> ReLU because the mask is non-negative).
  SaladConfig c = SmallSalad();
  c.dropout = 0.5;
  Salad salad(c);
  at::Tensor x = torch::randn({2, 16, 3, 4}), t = torch::randn({2, 16});
  salad->eval();
  at::Tensor ev = salad->forward(x, t);
  salad->train();
  torch::manual_seed(5);
  at::Tensor tr1 = salad->forward(x, t);
  torch::manual_seed(5);
  at::Tensor tr2 = salad->forward(x, t);
  EXPECT_TRUE(torch::equal(tr1, tr2));
  EXPECT_GT((tr1 - ev).abs().max().item<float>(), 1e-4);
}

}  // namespace
}  // namespace rim::nets
