#include "infer/match/matchers.h"

#include <gtest/gtest.h>
#include <torch/torch.h>

#include "data/core/check.h"

namespace rim::match {
namespace {

// B rows are a permutation of A's rows plus small noise: every pair is a mutual best match.
struct Planted {
  at::Tensor a, b, perm;  // b[:, perm[i]] ~ a[:, i]
};
Planted MakePlanted(int64_t batch, int64_t n, int64_t m, int64_t c, double noise) {
  Planted p;
  p.a = torch::randn({batch, n, c});
  at::Tensor extra = torch::randn({batch, m - n, c});
  at::Tensor b = torch::cat({p.a + noise * torch::randn({batch, n, c}), extra}, 1);
  p.perm = torch::randperm(m);
  at::Tensor inv = torch::argsort(p.perm);
  p.b = b.index({torch::indexing::Slice(), inv});  // b_new[k] = b[inv[k]] -> b_new[perm[i]] = b[i]
  return p;
}

TEST(DualSoftmax, RecoversPlantedPermutation) {
  Planted p = MakePlanted(1, 50, 80, 64, 0.05);
  Matches m = DualSoftmaxMatch(p.a, p.b);
  ASSERT_EQ(m.size(), 50);
  for (int64_t k = 0; k < 50; ++k) {
    EXPECT_EQ(m.indices[k][0].item<int64_t>(), 0);
    EXPECT_EQ(m.indices[k][1].item<int64_t>(), k);
    EXPECT_EQ(m.indices[k][2].item<int64_t>(), p.perm[k].item<int64_t>());
  }
  EXPECT_TRUE((m.scores > 0.01).all().item<bool>());
  EXPECT_TRUE((m.scores <= 1.0).all().item<bool>());
}

TEST(DualSoftmax, ProbabilitiesMatchTheDefinition) {
  at::Tensor a = torch::randn({2, 7, 16}), b = torch::randn({2, 9, 16});
  DualSoftmaxOptions o;
  at::Tensor P = DualSoftmaxProbabilities(a, b, o);
  at::Tensor an = a / a.norm(2, {-1}, true), bn = b / b.norm(2, {-1}, true);
  at::Tensor corr = torch::bmm(an.to(torch::kDouble), bn.to(torch::kDouble).transpose(1, 2)) * 20;
  at::Tensor ref = torch::softmax(corr, 1) * torch::softmax(corr, 2);
  EXPECT_TRUE(torch::allclose(P.to(torch::kDouble), ref, 1e-5, 1e-7));
  // Rows of softmax(dim=-1) sum to one, so every row of P sums to at most one.
  EXPECT_TRUE((P.sum(-1) <= 1 + 1e-6).all().item<bool>());
}

// The fused path selects exactly what the official mask on the full P selects, in order,
// for several chunk sizes, batch sizes and option sets.
TEST(DualSoftmax, FusedEqualsReferenceSelection) {
  for (int64_t batch : {1, 3}) {
    for (int64_t chunk : {-1, 0, 1, 7, 1000}) {  // -1: the CPU kernels
      for (int variant = 0; variant < 3; ++variant) {
        Planted p = MakePlanted(batch, 120, 150, 32, 0.3);
        DualSoftmaxOptions o;
        if (variant == 1) o = DualSoftmaxOptions{false, 1.0, 0.0};
        if (variant == 2) o.threshold = 0.1;
        o.chunk_rows = chunk;
        o.force_chunked = chunk >= 0;
        Matches ref = SelectMutualMaxima(DualSoftmaxProbabilities(p.a, p.b, o), o.threshold);
        Matches got = DualSoftmaxMatch(p.a, p.b, o);
        ASSERT_TRUE(torch::equal(got.indices, ref.indices))
            << "batch " << batch << " chunk " << chunk << " variant " << variant << ": "
            << got.size() << " vs " << ref.size() << " matches";
        EXPECT_TRUE(torch::allclose(got.scores, ref.scores, 1e-5, 1e-8));
        EXPECT_GT(ref.size(), 0);
      }
    }
  }
}

// Two identical columns in B tie exactly in every row: both are row maxima, and the official
// mask keeps both when they are column maxima too. The fused path keeps the same pairs.
TEST(DualSoftmax, TiesAreKeptLikeTheOfficialMask) {
  at::Tensor a = torch::randn({1, 5, 8});
  at::Tensor b = torch::cat({a.index({torch::indexing::Slice(), torch::indexing::Slice(0, 1)}),
                             a.index({torch::indexing::Slice(), torch::indexing::Slice(0, 1)}),
                             a.index({torch::indexing::Slice(), torch::indexing::Slice(1, 5)})},
                            1);
  DualSoftmaxOptions o;
  o.threshold = 0.0;
  Matches ref = SelectMutualMaxima(DualSoftmaxProbabilities(a, b, o), o.threshold);
  Matches got = DualSoftmaxMatch(a, b, o);
  EXPECT_TRUE(torch::equal(got.indices, ref.indices));
  o.force_chunked = true;
  EXPECT_TRUE(torch::equal(DualSoftmaxMatch(a, b, o).indices, ref.indices));
  // Row 0 of A matches both copies (columns 0 and 1).
  ASSERT_GE(got.size(), 2);
  EXPECT_EQ(got.indices[0][1].item<int64_t>(), 0);
  EXPECT_EQ(got.indices[0][2].item<int64_t>(), 0);
  EXPECT_EQ(got.indices[1][1].item<int64_t>(), 0);
  EXPECT_EQ(got.indices[1][2].item<int64_t>(), 1);
}

TEST(DualSoftmax, HighThresholdGivesNoMatches) {
  at::Tensor a = torch::randn({2, 30, 16}), b = torch::randn({2, 40, 16});
  DualSoftmaxOptions o;
  o.inv_temperature = 0.01;  // nearly uniform P ~ 1 / (30 * 40)
  Matches m = DualSoftmaxMatch(a, b, o);
  EXPECT_EQ(m.size(), 0);
  EXPECT_EQ(m.indices.sizes(), (std::vector<int64_t>{0, 3}));
}

TEST(DualSoftmax, UnbatchedInputAndKeypointGather) {
  at::Tensor a = torch::eye(4), b = torch::eye(4).flip({0});  // b[3 - i] = a[i]
  Matches m = DualSoftmaxMatch(a, b);
  ASSERT_EQ(m.size(), 4);
  at::Tensor ka = torch::arange(8, torch::kFloat).reshape({4, 2});
  at::Tensor kb = -torch::arange(8, torch::kFloat).reshape({4, 2});
  MatchedKeypoints kp = GatherMatchedKeypoints(ka, kb, m);
  for (int64_t i = 0; i < 4; ++i) {
    EXPECT_EQ(m.indices[i][2].item<int64_t>(), 3 - i);
    EXPECT_TRUE(torch::equal(kp.matches_a[i], ka[i]));
    EXPECT_TRUE(torch::equal(kp.matches_b[i], kb[3 - i]));
  }
  EXPECT_TRUE(torch::equal(kp.batch_ids, torch::zeros({4}, torch::kLong)));
}

TEST(DualSoftmax, RejectsBadInput) {
  EXPECT_THROW(DualSoftmaxMatch(torch::randn({1, 3, 8}), torch::randn({1, 3, 9})), rim::Error);
  EXPECT_THROW(DualSoftmaxMatch(torch::randn({2, 3, 8}), torch::randn({1, 3, 8})), rim::Error);
  DualSoftmaxOptions o;
  o.threshold = 1.5;
  EXPECT_THROW(DualSoftmaxMatch(torch::randn({3, 8}), torch::randn({3, 8}), o), rim::Error);
}

TEST(MutualNn, KnownAnswer) {
  // A0 and A1 both prefer B0, B0 prefers A0: only (0, 0) is mutual. A2 and B1 are mutual.
  at::Tensor a = torch::tensor({{1.0f, 0.0f, 0.0f}, {0.9f, 0.1f, 0.0f}, {0.0f, 0.0f, 1.0f}});
  at::Tensor b = torch::tensor({{1.0f, 0.0f, 0.0f}, {0.0f, 0.2f, 1.0f}});
  Matches m = MutualNearestNeighbours(a, b);
  ASSERT_EQ(m.size(), 2);
  EXPECT_TRUE(torch::equal(m.indices, torch::tensor({{0, 0, 0}, {0, 2, 1}}, torch::kLong)));
  EXPECT_NEAR(m.scores[0].item<float>(), 1.0f, 1e-6);
  EXPECT_NEAR(m.scores[1].item<float>(), 1.0f / std::sqrt(1.04f), 1e-6);
  MutualNnOptions o;
  o.min_similarity = 0.99;
  EXPECT_EQ(MutualNearestNeighbours(a, b, o).size(), 1);
}

TEST(MutualNn, BatchedPlantedPermutation) {
  Planted p = MakePlanted(3, 40, 60, 32, 0.05);
  Matches m = MutualNearestNeighbours(p.a, p.b);
  ASSERT_EQ(m.size(), 120);
  for (int64_t k = 0; k < 120; ++k) {
    EXPECT_EQ(m.indices[k][0].item<int64_t>(), k / 40);
    EXPECT_EQ(m.indices[k][1].item<int64_t>(), k % 40);
    EXPECT_EQ(m.indices[k][2].item<int64_t>(), p.perm[k % 40].item<int64_t>());
  }
}

TEST(Matchers, CudaAgreesWithCpu) {
  if (!torch::cuda::is_available()) GTEST_SKIP() << "no CUDA device";
  Planted p = MakePlanted(2, 300, 400, 64, 0.3);
  torch::Device cuda(torch::kCUDA);
  Matches cpu = DualSoftmaxMatch(p.a, p.b);
  Matches gpu = DualSoftmaxMatch(p.a.to(cuda), p.b.to(cuda));
  EXPECT_EQ(gpu.indices.device().type(), torch::kCUDA);
  EXPECT_TRUE(torch::equal(gpu.indices.cpu(), cpu.indices));
  EXPECT_TRUE(torch::allclose(gpu.scores.cpu(), cpu.scores, 1e-4, 1e-6));
  Matches mc = MutualNearestNeighbours(p.a, p.b);
  Matches mg = MutualNearestNeighbours(p.a.to(cuda), p.b.to(cuda));
  EXPECT_TRUE(torch::equal(mg.indices.cpu(), mc.indices));
}

}  // namespace
}  // namespace rim::match
