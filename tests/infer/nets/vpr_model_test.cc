#include <gtest/gtest.h>
#include <torch/torch.h>

#include <nlohmann/json.hpp>

#include "data/core/check.h"
#include "infer/nets/vpr_model.h"
#include "infer/weights/state_dict.h"

namespace rim::nets {
namespace {

VprModelConfig SmallVpr() {
  VprModelConfig c;
  c.backbone.model.img_size = 56;  // 4x4 grid
  c.backbone.model.embed_dim = 128;
  c.backbone.model.depth = 3;
  c.backbone.model.num_heads = 2;
  c.backbone.num_trainable_blocks = 1;
  c.aggregator.num_channels = 128;
  c.aggregator.num_clusters = 4;
  c.aggregator.cluster_dim = 8;
  c.aggregator.token_dim = 16;
  c.aggregator.hidden_dim = 32;
  return c;
}

weights::TensorMap StateOf(torch::nn::Module& m) {
  weights::TensorMap s;
  for (const auto& p : m.named_parameters()) s.Set(p.key(), p.value().detach().clone());
  return s;
}

TEST(VprModel, ConfigFromStateDictShapes) {
  VprModel model(SmallVpr());
  weights::TensorMap state = StateOf(*model);
  VprModelConfig inferred = VprModelConfig::FromStateDict(state);
  EXPECT_EQ(inferred.backbone.model.ToJson(), SmallVpr().backbone.model.ToJson());
  EXPECT_EQ(inferred.aggregator.ToJson(), SmallVpr().aggregator.ToJson());
  // A state dict without the aggregator is not a dino_salad checkpoint.
  EXPECT_THROW(VprModelConfig::FromStateDict(state.WithPrefixStripped("backbone.")), rim::Error);
}

TEST(VprModel, LoadsItsOwnStateDictByName) {
  VprModel a(SmallVpr()), b(SmallVpr());
  weights::TensorMap state = StateOf(*a);
  weights::LoadStateDict(*b, state);
  for (const auto& p : b->named_parameters()) {
    EXPECT_TRUE(torch::equal(p.value(), *state.Find(p.key()))) << p.key();
  }
  torch::NoGradGuard g;
  a->eval();
  b->eval();
  at::Tensor x = torch::randn({1, 3, 28, 42});
  EXPECT_TRUE(torch::equal(a->forward(x), b->forward(x)));
}

TEST(VprModel, BackboneShapesAndTrainableBlocks) {
  VprModel model(SmallVpr());
  model->eval();
  {
    torch::NoGradGuard g;
    VprOutputs out = model->ForwardWithDebug(torch::randn({2, 3, 42, 70}));
    EXPECT_EQ(out.backbone.features.sizes(), (std::vector<int64_t>{2, 128, 3, 5}));
    EXPECT_EQ(out.backbone.token.sizes(), (std::vector<int64_t>{2, 128}));
    EXPECT_EQ(out.descriptor.sizes(), (std::vector<int64_t>{2, 16 + 4 * 8}));
    // features[b, :, i, j] is patch token i * w + j after the final norm.
    at::Tensor tokens = model->backbone()
                            ->model()
                            ->ForwardFeatures(torch::randn({1, 3, 28, 28}))
                            .x_norm_patchtokens;
    EXPECT_EQ(tokens.size(1), 4);
  }
  auto trainable = [&](const std::string& key) {
    for (const auto& p : model->named_parameters()) {
      if (p.key() == key) return p.value().requires_grad();
    }
    ADD_FAILURE() << "no key " << key;
    return false;
  };
  EXPECT_FALSE(trainable("backbone.model.pos_embed"));
  EXPECT_FALSE(trainable("backbone.model.blocks.1.attn.qkv.weight"));
  EXPECT_TRUE(trainable("backbone.model.blocks.2.attn.qkv.weight"));
  EXPECT_TRUE(trainable("backbone.model.norm.weight"));
  EXPECT_TRUE(trainable("aggregator.dust_bin"));
  model->backbone()->SetTrainableBlocks(10);  // clamped: all blocks
  EXPECT_TRUE(trainable("backbone.model.blocks.0.mlp.fc1.weight"));
  EXPECT_FALSE(trainable("backbone.model.patch_embed.proj.weight"));

  // Gradients reach only the trainable part.
  model->backbone()->SetTrainableBlocks(1);
  model->train();
  model->forward(torch::randn({1, 3, 42, 42})).sum().backward();
  for (const auto& p : model->named_parameters()) {
    const bool has_grad = p.value().grad().defined();
    EXPECT_EQ(has_grad, p.value().requires_grad()) << p.key();
  }
}

TEST(VprModel, JsonRoundTrip) {
  VprModelConfig c = SmallVpr();
  EXPECT_EQ(VprModelConfig::FromJson(c.ToJson()).ToJson(), c.ToJson());
  EXPECT_EQ(VprModelConfig::Preset("paper").aggregator.DescriptorDim(), 8448);
  EXPECT_THROW(VprModelConfig::Preset("resnet"), rim::Error);
}

}  // namespace
}  // namespace rim::nets
