#include <gtest/gtest.h>
#include <torch/torch.h>

#include <cmath>
#include <fstream>
#include <nlohmann/json.hpp>

#include "data/core/check.h"
#include "infer/nets/dinov2.h"
#include "infer/nets/vpr_model.h"
#include "infer/weights/state_dict.h"
#include "tests/test_util.h"

namespace rim::nets {
namespace {

DinoV2Config SmallConfig() {
  DinoV2Config c;
  c.img_size = 70;  // 5x5 positional grid
  c.embed_dim = 8;
  c.depth = 2;
  c.num_heads = 2;
  return c;
}

// PyTorch's cubic convolution weights (A = -0.75) for fractional offset t.
std::array<double, 4> CubicWeights(double t) {
  const double a = -0.75;
  auto near = [a](double x) { return ((a + 2) * x - (a + 3)) * x * x + 1; };
  auto far = [a](double x) { return ((a * x - 5 * a) * x + 8 * a) * x - 4 * a; };
  return {far(t + 1), near(t), near(1 - t), far(2 - t)};
}

// Bicubic resampling of grid (M x M) at output (i, j) with the given scale factors, exactly as
// upsample_bicubic2d(align_corners=False, scales) maps pixels: src = (dst + 0.5) / scale - 0.5.
double BicubicAt(const at::Tensor& grid, int64_t i, int64_t j, double sy, double sx) {
  const int64_t m = grid.size(0);
  auto acc = grid.accessor<double, 2>();
  const double ry = (i + 0.5) / sy - 0.5, rx = (j + 0.5) / sx - 0.5;
  const int64_t y0 = static_cast<int64_t>(std::floor(ry)),
                x0 = static_cast<int64_t>(std::floor(rx));
  const auto wy = CubicWeights(ry - y0), wx = CubicWeights(rx - x0);
  double v = 0;
  for (int dy = 0; dy < 4; ++dy) {
    for (int dx = 0; dx < 4; ++dx) {
      const int64_t yy = std::clamp<int64_t>(y0 - 1 + dy, 0, m - 1);
      const int64_t xx = std::clamp<int64_t>(x0 - 1 + dx, 0, m - 1);
      v += wy[dy] * wx[dx] * acc[yy][xx];
    }
  }
  return v;
}

TEST(DinoV2, PositionalInterpolationUsesScaleFactorWithOffset) {
  DinoVisionTransformer vit(SmallConfig());
  {
    torch::NoGradGuard g;
    vit->pos_embed().normal_();
  }
  const int64_t h = 98, w = 126;  // 7 x 9 patches from a 5 x 5 grid
  at::Tensor pos = vit->InterpolatePosEncoding(1 + 7 * 9, h, w);
  ASSERT_EQ(pos.sizes(), (std::vector<int64_t>{1, 1 + 63, 8}));
  // The cls position passes through unchanged.
  EXPECT_TRUE(torch::equal(pos[0][0], vit->pos_embed()[0][0]));
  const double sy = (7 + 0.1) / 5, sx = (9 + 0.1) / 5;
  double max_err = 0, max_size_based_diff = 0;
  for (int64_t c = 0; c < 8; ++c) {
    at::Tensor grid =
        vit->pos_embed()[0].slice(0, 1).select(1, c).reshape({5, 5}).to(torch::kDouble);
    for (int64_t i = 0; i < 7; ++i) {
      for (int64_t j = 0; j < 9; ++j) {
        const double got = pos[0][1 + i * 9 + j][c].item<double>();
        max_err = std::max(max_err, std::abs(got - BicubicAt(grid, i, j, sy, sx)));
        // What size=(7, 9) would give (scale 7/5, 9/5): must be visibly different.
        max_size_based_diff =
            std::max(max_size_based_diff, std::abs(got - BicubicAt(grid, i, j, 7.0 / 5, 9.0 / 5)));
      }
    }
  }
  EXPECT_LT(max_err, 1e-5);
  EXPECT_GT(max_size_based_diff, 1e-2);
}

TEST(DinoV2, TrainingResolutionSquareInputSkipsInterpolation) {
  DinoVisionTransformer vit(SmallConfig());
  at::Tensor pos = vit->InterpolatePosEncoding(1 + 25, 70, 70);
  EXPECT_EQ(pos.data_ptr(), vit->pos_embed().data_ptr());
}

TEST(DinoV2, RejectsSidesThatAreNotMultiplesOf14) {
  DinoVisionTransformer vit(SmallConfig());
  torch::NoGradGuard g;
  EXPECT_THROW(vit->ForwardFeatures(torch::zeros({1, 3, 70, 71})), rim::Error);
  EXPECT_THROW(vit->ForwardFeatures(torch::zeros({1, 3, 13, 14})), rim::Error);
  EXPECT_THROW(vit->ForwardFeatures(torch::zeros({1, 4, 14, 14})), rim::Error);
  try {
    vit->ForwardFeatures(torch::zeros({1, 3, 28, 30}));
    FAIL() << "no error";
  } catch (const rim::Error& e) {
    EXPECT_NE(std::string(e.what()).find("28x30"), std::string::npos) << e.what();
  }
}

TEST(DinoV2, ForwardFeatureShapesAndTokenOrder) {
  DinoV2Config c = SmallConfig();
  c.num_register_tokens = 2;
  DinoVisionTransformer vit(c);
  InitDinoV2Weights(vit);
  vit->eval();
  torch::NoGradGuard g;
  at::Tensor x = torch::randn({2, 3, 42, 56});
  DinoV2Features f = vit->ForwardFeatures(x);
  EXPECT_EQ(f.x_norm_clstoken.sizes(), (std::vector<int64_t>{2, 8}));
  EXPECT_EQ(f.x_norm_regtokens.sizes(), (std::vector<int64_t>{2, 2, 8}));
  EXPECT_EQ(f.x_norm_patchtokens.sizes(), (std::vector<int64_t>{2, 12, 8}));
  EXPECT_EQ(f.x_prenorm.sizes(), (std::vector<int64_t>{2, 15, 8}));
  // The final norm is applied per token: normalised tokens have zero mean over channels
  // (before the affine part, which is the identity after InitDinoV2Weights).
  EXPECT_LT(f.x_norm_patchtokens.mean(-1).abs().max().item<double>(), 1e-5);
  // Registers sit between cls and patches, and the patch tokens do not depend on the batch.
  DinoV2Features f1 = vit->ForwardFeatures(x.slice(0, 1, 2));
  EXPECT_TRUE(torch::allclose(f1.x_norm_patchtokens[0], f.x_norm_patchtokens[1], 1e-5, 1e-5));
}

TEST(DinoV2, SwiGluFfnOfViTg) {
  EXPECT_EQ(DinoV2Config::ViTG14().FfnHiddenDim(), 4096);
  DinoV2Config c = SmallConfig();
  c.embed_dim = 12;
  c.num_heads = 2;
  c.ffn_layer = "swiglufused";
  DinoVisionTransformer vit(c);
  const int hidden = (static_cast<int>(48 * 2.0 / 3.0) + 7) / 8 * 8;  // 32
  ASSERT_EQ(c.FfnHiddenDim(), hidden);
  weights::TensorMap m = weights::StateDict(*vit);
  EXPECT_EQ(m.At("blocks.0.mlp.w12.weight").sizes(), (std::vector<int64_t>{2 * hidden, 12}));
  EXPECT_EQ(m.At("blocks.1.mlp.w3.weight").sizes(), (std::vector<int64_t>{12, hidden}));
  EXPECT_FALSE(m.Contains("blocks.0.mlp.fc1.weight"));
  torch::NoGradGuard g;
  EXPECT_EQ(vit->ForwardFeatures(torch::randn({1, 3, 28, 28})).x_norm_clstoken.size(1), 12);
}

TEST(DinoV2, ConfigJsonRoundTripAndErrors) {
  for (const char* name : {"vits14", "dinov2_vitb14", "vitl14", "vitg14", "tiny"}) {
    DinoV2Config c = DinoV2Config::Preset(name);
    EXPECT_EQ(DinoV2Config::FromJson(c.ToJson()).ToJson(), c.ToJson()) << name;
  }
  EXPECT_THROW(DinoV2Config::Preset("vitx14"), rim::Error);
  EXPECT_THROW(DinoV2Config::FromJson(nlohmann::json{{"embed_dm", 3}}), rim::Error);
  EXPECT_THROW(DinoV2Config::FromJson(nlohmann::json{{"embed_dim", 100}, {"num_heads", 3}}),
               rim::Error);
  EXPECT_THROW(DinoV2Config::FromJson(nlohmann::json{{"block_chunks", 4}}), rim::Error);
  EXPECT_THROW(DinoV2Config::FromJson(nlohmann::json{{"ffn_layer", "identity"}}), rim::Error);
}

// Keys, order and shapes of the full-size official models (reference/manifests).
std::vector<std::pair<std::string, std::vector<int64_t>>> ReadManifest(const std::string& name) {
  const std::string path = test::ReferenceDir() + "/manifests/" + name + ".json";
  std::ifstream in(path);
  if (!in) return {};
  nlohmann::json j = nlohmann::json::parse(in);
  std::vector<std::pair<std::string, std::vector<int64_t>>> out;
  for (const auto& t : j.at("tensors")) {
    out.emplace_back(t.at("key").get<std::string>(), t.at("shape").get<std::vector<int64_t>>());
  }
  return out;
}

void ExpectSameKeys(const torch::nn::Module& module,
                    const std::vector<std::pair<std::string, std::vector<int64_t>>>& want) {
  const auto got = weights::StateDict(module).items();
  ASSERT_EQ(got.size(), want.size());
  for (size_t i = 0; i < want.size(); ++i) {
    EXPECT_EQ(got[i].first, want[i].first) << "at position " << i;
    EXPECT_EQ(got[i].second.sizes().vec(), want[i].second) << want[i].first;
  }
}

TEST(DinoV2, ManifestViTB14) {
  auto want = ReadManifest("dinov2_vitb14");
  if (want.empty()) GTEST_SKIP() << "no manifests under " << test::ReferenceDir();
  DinoVisionTransformer vit(DinoV2Config::ViTB14());
  ExpectSameKeys(*vit, want);
}

TEST(DinoV2, ManifestViTL14) {
  auto want = ReadManifest("dinov2_vitl14");
  if (want.empty()) GTEST_SKIP() << "no manifests under " << test::ReferenceDir();
  DinoVisionTransformer vit(DinoV2Config::ViTL14());
  ExpectSameKeys(*vit, want);
}

TEST(VprModel, ManifestDinoSalad) {
  auto want = ReadManifest("dino_salad");
  if (want.empty()) GTEST_SKIP() << "no manifests under " << test::ReferenceDir();
  VprModel model(VprModelConfig::Paper());
  ExpectSameKeys(*model, want);
  EXPECT_EQ(model->config().aggregator.DescriptorDim(), 8448);
}

}  // namespace
}  // namespace rim::nets
