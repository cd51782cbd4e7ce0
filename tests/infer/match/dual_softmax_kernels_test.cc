// The dual softmax's SIMD kernels (infer/match/dual_softmax_kernels.h): their statistics against
// torch's logsumexp, their candidate lists against brute force, and every CPU build (AVX-512,
// AVX2, the scalar path) against the official selection on the full P.
#include "infer/match/dual_softmax_kernels.h"

#include <gtest/gtest.h>
#include <torch/torch.h>

#include <cmath>
#include <limits>
#include <string>
#include <vector>

#include "infer/match/matchers.h"

namespace rim::match {
namespace {

using detail::DualSoftmaxKernels;

std::vector<const DualSoftmaxKernels*> AvailableBuilds() {
  std::vector<const DualSoftmaxKernels*> builds;
  for (const DualSoftmaxKernels* k :
       {detail::DualSoftmaxKernelsAvx512(), detail::DualSoftmaxKernelsAvx2()}) {
    if (k != nullptr) builds.push_back(k);
  }
  return builds;
}

// Runs `body` with SelectDualSoftmaxKernels() forced to `kernels`, restoring it afterwards.
template <class F>
void WithKernels(const DualSoftmaxKernels* kernels, F&& body) {
  detail::KernelOverride previous = detail::OverrideDualSoftmaxKernels({true, kernels});
  body();
  detail::OverrideDualSoftmaxKernels(previous);
}

TEST(DualSoftmaxKernels, SelectionFollowsTheCpu) {
  const DualSoftmaxKernels* chosen = detail::SelectDualSoftmaxKernels();
  const DualSoftmaxKernels* avx512 = detail::DualSoftmaxKernelsAvx512();
  if (avx512 != nullptr) {
    EXPECT_EQ(chosen, avx512);
    EXPECT_EQ(std::string(chosen->isa), "avx512");
  } else {
    EXPECT_EQ(chosen, detail::DualSoftmaxKernelsAvx2());
  }
  WithKernels(nullptr, [] { EXPECT_EQ(detail::SelectDualSoftmaxKernels(), nullptr); });
  EXPECT_EQ(detail::SelectDualSoftmaxKernels(), chosen);
}

// Row statistics on a matrix whose width leaves a tail for both vector widths (16 and 8 lanes).
TEST(DualSoftmaxKernels, RowStatisticsMatchTorch) {
  if (AvailableBuilds().empty()) GTEST_SKIP() << "CPU has neither AVX-512 nor AVX2 + FMA";
  torch::manual_seed(3);
  const int64_t n = 37, m = 53, cap = 4;
  at::Tensor s = torch::rand({n, m}) * 2 - 1;  // cosines in [-1, 1)
  const float scale = 20.0f, shift = 20.0f, offset = -1.5f;
  at::Tensor c = s * scale;
  at::Tensor ref_lr = at::logsumexp(c.to(torch::kDouble), {1});
  at::Tensor ref_col = (c.to(torch::kDouble) - shift).exp().sum(0);
  for (const DualSoftmaxKernels* k : AvailableBuilds()) {
    SCOPED_TRACE(k->isa);
    std::vector<float> lr(n), col_sum(m, 0.0f), col_max(m, -INFINITY), cand_c(n * cap);
    std::vector<int32_t> count(n), cand_j(n * cap);
    // Two calls over consecutive row ranges accumulate like one.
    k->row_stats(s.data_ptr<float>(), m, 0, 20, scale, shift, offset, cap, lr.data(),
                 col_sum.data(), col_max.data(), count.data(), cand_j.data(), cand_c.data());
    k->row_stats(s.data_ptr<float>(), m, 20, n, scale, shift, offset, cap, lr.data(),
                 col_sum.data(), col_max.data(), count.data(), cand_j.data(), cand_c.data());
    for (int64_t i = 0; i < n; ++i) {
      EXPECT_NEAR(lr[i], ref_lr[i].item<double>(), 2e-5 * std::fabs(ref_lr[i].item<double>()));
      // Candidates: c_ij > lr_i + offset, j ascending, the first `cap` stored.
      std::vector<int32_t> want;
      const float* ci = c.data_ptr<float>() + i * m;
      for (int64_t j = 0; j < m; ++j) {
        if (ci[j] > lr[i] + offset) want.push_back(static_cast<int32_t>(j));
      }
      ASSERT_EQ(count[i], static_cast<int32_t>(want.size())) << "row " << i;
      for (int64_t q = 0; q < std::min<int64_t>(cap, count[i]); ++q) {
        EXPECT_EQ(cand_j[i * cap + q], want[q]);
        EXPECT_EQ(cand_c[i * cap + q], ci[want[q]]);
      }
    }
    for (int64_t j = 0; j < m; ++j) {
      const double ref = ref_col[j].item<double>();
      EXPECT_NEAR(col_sum[j], ref, 2e-5 * ref) << "column " << j;
      float want_max = -INFINITY;
      for (int64_t i = 0; i < n; ++i) {
        want_max = std::max(want_max, c[i][j].item<float>() - lr[i] * 0.5f);
      }
      EXPECT_EQ(col_max[j], want_max) << "column " << j;
    }
    float lo = 0, hi = 0;
    k->min_max(s.data_ptr<float>(), n * m, &lo, &hi);
    EXPECT_EQ(lo, s.min().item<float>());
    EXPECT_EQ(hi, s.max().item<float>());
  }
}

// row_matches against a brute-force scan, with exact ties planted across a vector boundary.
TEST(DualSoftmaxKernels, RowMatchesFindEveryTiedMaximum) {
  if (AvailableBuilds().empty()) GTEST_SKIP() << "CPU has neither AVX-512 nor AVX2 + FMA";
  const int64_t m = 45;
  std::vector<float> row(m), half_lc(m, 1.0f), col_max(m);
  for (int64_t j = 0; j < m; ++j) row[j] = 0.01f * static_cast<float>(j % 7);
  for (int64_t j : {3, 17, 44}) row[j] = 0.5f;  // three exact maxima, one in each lane tail
  const float scale = 2.0f, half_lr = 0.25f;
  for (int64_t j = 0; j < m; ++j) col_max[j] = row[j] * scale - half_lr;
  col_max[17] += 1.0f;  // column 17's maximum lies in another row
  for (const DualSoftmaxKernels* k : AvailableBuilds()) {
    SCOPED_TRACE(k->isa);
    std::vector<int32_t> js(m);
    std::vector<float> cs(m);
    const int64_t count = k->row_matches(row.data(), m, scale, half_lc.data(), half_lr,
                                         col_max.data(), js.data(), cs.data());
    ASSERT_EQ(count, 2);
    EXPECT_EQ(js[0], 3);
    EXPECT_EQ(js[1], 44);
    EXPECT_EQ(cs[0], 1.0f);
    EXPECT_EQ(cs[1], 1.0f);
  }
}

// Every CPU build selects exactly what the official mask on the full P selects, over shapes with
// vector tails, thresholds that prune or not (0 sweeps every row in full), unnormalised inputs
// (the min/max shift) and a temperature beyond the fixed shift's range.
TEST(DualSoftmaxKernels, EveryBuildEqualsTheOfficialSelection) {
  std::vector<const DualSoftmaxKernels*> builds = AvailableBuilds();
  builds.push_back(nullptr);  // the scalar path
  torch::manual_seed(11);
  struct Shape {
    int64_t batch, n, m, c;
    double noise;
  };
  const std::vector<Shape> shapes = {{1, 1, 1, 8, 0.1},    {1, 5, 3, 8, 0.1},
                                     {2, 17, 33, 16, 0.2}, {1, 120, 150, 32, 0.3},
                                     {3, 64, 71, 32, 0.5}, {1, 333, 290, 64, 0.4}};
  struct Opt {
    bool normalize;
    double inv_temperature, threshold;
  };
  const std::vector<Opt> opts = {{true, 20, 0.01}, {true, 20, 0.0},  {true, 20, 0.2},
                                 {false, 1, 0.0},  {false, 1, 0.01}, {true, 50, 0.01},
                                 {true, 5, 0.001}};
  int64_t total_matches = 0;
  for (const Shape& sh : shapes) {
    at::Tensor a = torch::randn({sh.batch, sh.n, sh.c});
    at::Tensor b = torch::randn({sh.batch, sh.m, sh.c});
    const int64_t k = std::min(sh.n, sh.m);
    b.slice(1, 0, k).copy_(a.slice(1, 0, k) + sh.noise * torch::randn({sh.batch, k, sh.c}));
    for (const Opt& op : opts) {
      DualSoftmaxOptions o;
      o.normalize = op.normalize;
      o.inv_temperature = op.inv_temperature;
      o.threshold = op.threshold;
      Matches ref = SelectMutualMaxima(DualSoftmaxProbabilities(a, b, o), o.threshold);
      total_matches += ref.size();
      for (const DualSoftmaxKernels* kern : builds) {
        WithKernels(kern, [&] {
          Matches got = DualSoftmaxMatch(a, b, o);
          ASSERT_TRUE(torch::equal(got.indices, ref.indices))
              << (kern ? kern->isa : "scalar") << " " << sh.batch << "x" << sh.n << "x" << sh.m
              << " normalize " << op.normalize << " t " << op.inv_temperature << " threshold "
              << op.threshold << ": " << got.size() << " vs " << ref.size() << " matches";
          EXPECT_TRUE(torch::allclose(got.scores, ref.scores, 1e-5, 1e-8));
        });
      }
    }
  }
  EXPECT_GT(total_matches, 1000);
}

// The paper-size case the benchmark times: 2,000 x 2,000 keypoints, 256-d, the demo defaults.
TEST(DualSoftmaxKernels, PaperSizeEqualsTheOfficialSelection) {
  torch::manual_seed(5);
  at::Tensor a = torch::randn({1, 2000, 256});
  at::Tensor b = torch::randn({1, 2000, 256});
  b.slice(1, 0, 1200).copy_(a.slice(1, 0, 1200) + 0.6 * torch::randn({1, 1200, 256}));
  DualSoftmaxOptions o;
  Matches ref = SelectMutualMaxima(DualSoftmaxProbabilities(a, b, o), o.threshold);
  Matches got = DualSoftmaxMatch(a, b, o);
  EXPECT_GT(ref.size(), 1000);
  EXPECT_TRUE(torch::equal(got.indices, ref.indices)) << got.size() << " vs " << ref.size();
  // Scores: the float32 correlation itself puts the official P ~3e-5 (relative) off the float64
  // truth at this size; ours must be as close to that truth.
  at::Tensor ad = a.to(torch::kDouble), bd = b.to(torch::kDouble);
  ad = ad / ad.norm(2, {-1}, true);
  bd = bd / bd.norm(2, {-1}, true);
  at::Tensor corr = torch::bmm(ad, bd.transpose(1, 2)) * 20;
  at::Tensor truth =
      (corr.softmax(1) * corr.softmax(2))
          .index({ref.indices.select(1, 0), ref.indices.select(1, 1), ref.indices.select(1, 2)});
  const double ours = ((got.scores - truth).abs() / truth).max().item<double>();
  const double official = ((ref.scores - truth).abs() / truth).max().item<double>();
  EXPECT_LT(ours, 5e-5) << "official " << official;
  EXPECT_LT(ours, 2.0 * official + 1e-6) << "official " << official;
}

// Inputs the kernels decline go to the torch-op path, which follows the official semantics:
// a zero descriptor makes every P NaN (no matches); a spread over 80 needs per-row shifts.
TEST(DualSoftmaxKernels, DeclinedInputsFollowTheOfficialPath) {
  torch::manual_seed(2);
  at::Tensor a = torch::randn({1, 40, 16}), b = torch::randn({1, 50, 16});
  b.slice(1, 0, 40).copy_(a + 0.1 * torch::randn({1, 40, 16}));
  DualSoftmaxOptions o;
  at::Tensor a_zero = a.clone();
  a_zero[0][7].zero_();
  Matches ref = SelectMutualMaxima(DualSoftmaxProbabilities(a_zero, b, o), o.threshold);
  EXPECT_EQ(ref.size(), 0);
  EXPECT_EQ(DualSoftmaxMatch(a_zero, b, o).size(), 0);
  DualSoftmaxOptions wide{false, 1.0, 0.0};
  at::Tensor a_big = a * 10, b_big = b * 10;  // |S| up to a few thousand
  Matches ref_wide = SelectMutualMaxima(DualSoftmaxProbabilities(a_big, b_big, wide), 0.0);
  Matches got_wide = DualSoftmaxMatch(a_big, b_big, wide);
  EXPECT_GT(ref_wide.size(), 0);
  EXPECT_TRUE(torch::equal(got_wide.indices, ref_wide.indices));
}

}  // namespace
}  // namespace rim::match
