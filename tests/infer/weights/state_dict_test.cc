#include "infer/weights/state_dict.h"

#include <gtest/gtest.h>
#include <torch/torch.h>

#include "data/core/check.h"
#include "data/core/strings.h"
#include "tests/test_util.h"

namespace rim::weights {
namespace {

// A small net with parameters, buffers (BatchNorm's running stats and num_batches_tracked) and
// nesting, so state-dict order and names are those PyTorch would give.
struct BlockImpl : torch::nn::Module {
  BlockImpl() {
    gamma = register_parameter("gamma", torch::ones({4}));
    conv = register_module("conv", torch::nn::Conv2d(torch::nn::Conv2dOptions(2, 4, 3)));
    bn = register_module("bn", torch::nn::BatchNorm2d(4));
  }
  torch::Tensor gamma;
  torch::nn::Conv2d conv{nullptr};
  torch::nn::BatchNorm2d bn{nullptr};
};
TORCH_MODULE(Block);

struct NetImpl : torch::nn::Module {
  NetImpl() {
    token = register_parameter("cls_token", torch::zeros({1, 1, 4}));
    blocks = register_module("blocks", torch::nn::ModuleList(Block(), Block()));
    norm = register_module("norm", torch::nn::LayerNorm(torch::nn::LayerNormOptions({4})));
  }
  torch::Tensor token;
  torch::nn::ModuleList blocks{nullptr};
  torch::nn::LayerNorm norm{nullptr};
};
TORCH_MODULE(Net);

const std::vector<std::string> kNetKeys = {
    "cls_token",
    "blocks.0.gamma",
    "blocks.0.conv.weight",
    "blocks.0.conv.bias",
    "blocks.0.bn.weight",
    "blocks.0.bn.bias",
    "blocks.0.bn.running_mean",
    "blocks.0.bn.running_var",
    "blocks.0.bn.num_batches_tracked",
    "blocks.1.gamma",
    "blocks.1.conv.weight",
    "blocks.1.conv.bias",
    "blocks.1.bn.weight",
    "blocks.1.bn.bias",
    "blocks.1.bn.running_mean",
    "blocks.1.bn.running_var",
    "blocks.1.bn.num_batches_tracked",
    "norm.weight",
    "norm.bias",
};

using test::ErrorOf;

// Random values for every key of `net`, in float16 (as the fixtures store them) with an int64
// num_batches_tracked.
TensorMap RandomHalfWeights(const Net& net, const std::string& prefix = "") {
  TensorMap out;
  const TensorMap sd = StateDict(*net);
  for (const auto& [name, t] : sd.items()) {
    if (t.scalar_type() == at::kLong) {
      out.Set(prefix + name, torch::full(t.sizes(), 17, torch::kLong));
    } else {
      out.Set(prefix + name, torch::randn(t.sizes()).to(torch::kHalf));
    }
  }
  return out;
}

TEST(StateDict, NamesFollowPytorchOrder) {
  Net net;
  EXPECT_EQ(StateDict(*net).Names(), kNetKeys);
}

TEST(LoadStateDict, CopiesByNameWithDtypeCastWithoutGrad) {
  Net net;
  const TensorMap w = RandomHalfWeights(net);
  LoadReport r = LoadStateDict(*net, w);
  EXPECT_EQ(r.loaded.size(), kNetKeys.size());
  EXPECT_TRUE(r.missing.empty());
  TensorMap after = StateDict(*net);
  for (const auto& [name, t] : after.items()) {
    if (name.find("num_batches_tracked") != std::string::npos) {
      EXPECT_EQ(t.scalar_type(), at::kLong);
      EXPECT_EQ(t.item<int64_t>(), 17) << name;
    } else {
      EXPECT_EQ(t.scalar_type(), at::kFloat) << name;
      EXPECT_TRUE(torch::equal(t, w.At(name).to(torch::kFloat))) << name;
    }
  }
  EXPECT_TRUE(net->token.requires_grad());  // still a parameter
  EXPECT_FALSE(net->token.grad_fn());       // copy was not recorded
}

TEST(LoadStateDict, PrefixesSelectAndRename) {
  Net net;
  TensorMap w = RandomHalfWeights(net, "backbone.model.");
  w.Set("aggregator.dust_bin", torch::ones({}));
  LoadOptions o;
  o.strip_prefix = "backbone.model.";
  LoadStateDict(*net, w, o);
  EXPECT_TRUE(
      torch::equal(net->norm->weight, w.At("backbone.model.norm.weight").to(torch::kFloat)));

  // add_prefix: a checkpoint of one Block loaded into blocks.1.
  Net net2;
  TensorMap block;
  const TensorMap all = RandomHalfWeights(net);
  for (const auto& [n, t] : all.items()) {
    if (StartsWith(n, "blocks.0.")) block.Set(n.substr(9), t);
  }
  LoadOptions o2;
  o2.add_prefix = "blocks.1.";
  o2.strict = false;
  LoadReport r = LoadStateDict(*net2, block, o2);
  EXPECT_EQ(r.loaded.size(), 8u);
  EXPECT_EQ(r.missing.size(), kNetKeys.size() - 8);
  EXPECT_TRUE(r.unexpected.empty());
}

TEST(LoadStateDict, MismatchesFailWithNamesAndShapesAndLoadNothing) {
  Net net;
  const at::Tensor before = net->blocks[0]->as<Block>()->conv->weight.clone();
  TensorMap w = RandomHalfWeights(net);
  w.Erase("norm.bias");
  w.Set("head.weight", torch::zeros({3, 2}));
  w.Set("blocks.0.conv.weight", torch::zeros({4, 2, 5, 5}));
  const std::string msg = ErrorOf([&] { LoadStateDict(*net, w); });
  EXPECT_NE(msg.find("missing from the checkpoint (1)"), std::string::npos) << msg;
  EXPECT_NE(msg.find("norm.bias [4] Float"), std::string::npos) << msg;
  EXPECT_NE(msg.find("unexpected in the checkpoint (1)"), std::string::npos) << msg;
  EXPECT_NE(msg.find("head.weight [3, 2] Float"), std::string::npos) << msg;
  EXPECT_NE(
      msg.find("blocks.0.conv.weight: checkpoint [4, 2, 5, 5] Float, module [4, 2, 3, 3] Float"),
      std::string::npos)
      << msg;
  EXPECT_TRUE(torch::equal(net->blocks[0]->as<Block>()->conv->weight, before));  // untouched

  // Non-strict tolerates missing/unexpected keys but never a wrong shape.
  LoadOptions lax;
  lax.strict = false;
  EXPECT_NE(ErrorOf([&] { LoadStateDict(*net, w, lax); }).find("wrong shape"), std::string::npos);
  w.Set("blocks.0.conv.weight", torch::zeros({4, 2, 3, 3}));
  LoadReport r = LoadStateDict(*net, w, lax);
  EXPECT_EQ(r.missing, std::vector<std::string>{"norm.bias"});
  EXPECT_EQ(r.unexpected, std::vector<std::string>{"head.weight"});

  // Floats never go into the int64 counter.
  TensorMap f = RandomHalfWeights(net);
  f.Set("blocks.1.bn.num_batches_tracked", torch::zeros({}));
  EXPECT_NE(ErrorOf([&] { LoadStateDict(*net, f); }).find("cannot go into Long"),
            std::string::npos);

  LoadOptions bad_prefix;
  bad_prefix.strip_prefix = "encoder.";
  EXPECT_NE(ErrorOf([&] {
              LoadStateDict(*net, f, bad_prefix);
            }).find("no checkpoint key starts with 'encoder.'"),
            std::string::npos);
}

TEST(ExtractStateDict, PicksTheModelLevelOfTrainingFiles) {
  TensorMap lightning;
  lightning.Set("state_dict.backbone.model.cls_token", torch::zeros({1}));
  lightning.Set("optimizer_states.0.state.0.exp_avg", torch::zeros({1}));
  EXPECT_EQ(ExtractStateDict(lightning).Names(),
            std::vector<std::string>{"backbone.model.cls_token"});

  TensorMap training;
  training.Set("model.w", torch::zeros({1}));
  training.Set("optimizer.state.0.exp_avg", torch::zeros({1}));
  EXPECT_EQ(ExtractStateDict(training).Names(), std::vector<std::string>{"w"});

  TensorMap ddp;
  ddp.Set("module.a", torch::zeros({1}));
  ddp.Set("module.b", torch::zeros({1}));
  EXPECT_EQ(ExtractStateDict(ddp).Names(), (std::vector<std::string>{"a", "b"}));

  TensorMap plain;  // a SALAD-like state dict stays as it is, "model." inside included
  plain.Set("backbone.model.cls_token", torch::zeros({1}));
  plain.Set("model.x", torch::zeros({1}));
  EXPECT_EQ(ExtractStateDict(plain).Names(), plain.Names());
}

}  // namespace
}  // namespace rim::weights
