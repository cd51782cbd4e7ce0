// bf16 autocast (infer/core/precision.h): matrix products inside the guard run in bfloat16, close
// to the float32 product but not equal to it; the guard restores float32 when it ends.
#include "infer/core/precision.h"

#include <gtest/gtest.h>
#include <torch/torch.h>

#include "data/core/check.h"
#include "tests/test_util.h"

namespace rim {
namespace {

TEST(Precision, AutocastGuardScopesBfloat16MatrixProducts) {
  const at::Tensor a = torch::randn({8, 16}), b = torch::randn({16, 4});
  const at::Tensor fp32 = at::mm(a, b);  // the float32 product, computed outside any autocast
  EXPECT_EQ(fp32.scalar_type(), torch::kFloat32);
  {
    AutocastGuard g(Precision::kBFloat16, c10::Device(c10::kCPU));
    const at::Tensor c = at::mm(a, b);
    EXPECT_EQ(c.scalar_type(), torch::kBFloat16);
    // bfloat16 keeps 8 mantissa bits: the product is close to float32's (relative error ~2^-8 per
    // operand, entries of size ~4 here), but not equal to it.
    const double err = test::MaxAbs(c.to(torch::kFloat32), fp32);
    EXPECT_GT(err, 1e-4) << "the autocast product equals float32's: not computed in bfloat16";
    EXPECT_TRUE(test::AllNear(c.to(torch::kFloat32), fp32, 0.1));
    {
      AutocastGuard off(Precision::kFloat32, c10::Device(c10::kCPU));  // no-op inside
      EXPECT_EQ(at::mm(a, b).scalar_type(), torch::kBFloat16);
    }
  }
  EXPECT_EQ(at::mm(a, b).scalar_type(), torch::kFloat32);  // restored
  EXPECT_EQ(ParsePrecision("bf16"), Precision::kBFloat16);
  EXPECT_EQ(PrecisionName(ParsePrecision("fp32")), "fp32");
  EXPECT_THROW(ParsePrecision("fp8"), rim::Error);
}

// CUDA variant: on a GPU the guard switches CUDA's autocast (not the CPU's) and restores it.
// Skips without a CUDA device.
TEST(Precision, AutocastCacheScopeCastsFixedWeightsOncePerScope) {
  // A weight as a module holds it (a leaf that requires grad: what autocast caches) and an input.
  at::Tensor w = torch::randn({4, 16}).requires_grad_(true);
  const at::Tensor x = torch::randn({8, 16});
  const c10::Device cpu(c10::kCPU);
  const auto pass = [&] {
    torch::NoGradGuard no_grad;
    AutocastGuard g(Precision::kBFloat16, cpu);
    return at::linear(x, w).to(torch::kFloat32);
  };
  const auto bump = [&] {
    torch::NoGradGuard no_grad;
    w.add_(1.0);
  };
  const at::Tensor first = pass();
  bump();
  // Without a scope each guard casts anew: the changed weight shows.
  EXPECT_GT(test::MaxAbs(pass(), first), 1.0);
  {
    AutocastCacheScope scope(Precision::kBFloat16);
    const at::Tensor cached = pass();
    bump();
    // Inside the scope the second pass reuses the first pass's bfloat16 copy of the weight: the
    // change made between them is not seen (which is why the scope is for fixed weights).
    EXPECT_TRUE(torch::equal(pass(), cached));
  }
  // The scope's end clears the cache: the weight is cast again.
  const at::Tensor after = pass();
  bump();
  EXPECT_GT(test::MaxAbs(pass(), after), 1.0);
  AutocastCacheScope fp32_scope(Precision::kFloat32);  // nothing for float32
  const at::Tensor before = pass();
  bump();
  EXPECT_GT(test::MaxAbs(pass(), before), 1.0);
}

TEST(Precision, CudaAutocastGuardScopesBfloat16MatrixProducts) {
  if (!torch::cuda::is_available()) GTEST_SKIP() << "no CUDA device: CUDA variant skipped";
  const c10::Device gpu(c10::kCUDA);
  const at::Tensor a = torch::randn({8, 16}).to(gpu), b = torch::randn({16, 4}).to(gpu);
  const at::Tensor fp32 = at::mm(a, b);
  {
    AutocastGuard g(Precision::kBFloat16, gpu);
    const at::Tensor c = at::mm(a, b);
    EXPECT_EQ(c.scalar_type(), torch::kBFloat16);
    EXPECT_TRUE(test::AllNear(c.to(torch::kFloat32), fp32, 0.1));
    EXPECT_EQ(at::mm(a.cpu(), b.cpu()).scalar_type(), torch::kFloat32);  // the CPU is not switched
  }
  EXPECT_EQ(at::mm(a, b).scalar_type(), torch::kFloat32);  // restored
}

}  // namespace
}  // namespace rim
