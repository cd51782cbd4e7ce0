#include "infer/nets/vpr_model.h"

#include <ATen/record_function.h>

#include <torch/torch.h>

#include <algorithm>
#include <cmath>
#include <nlohmann/json.hpp>

#include "data/core/check.h"
#include "data/core/strings.h"

namespace rim::nets {

// ---------------------------------------------------------------------------------------------
// Backbone wrapper

DinoV2BackboneImpl::DinoV2BackboneImpl(const DinoV2BackboneConfig& config) : config_(config) {
  model_ = register_module("model", DinoVisionTransformer(config_.model));
  SetTrainableBlocks(config_.num_trainable_blocks);
}

void DinoV2BackboneImpl::SetTrainableBlocks(int n) {
  const int depth = model_->depth();
  num_trainable_ = std::clamp(n, 0, depth);
  const int first_trainable = depth - num_trainable_;
  for (auto& p : model_->named_parameters()) {
    bool trainable = false;
    const std::string& name = p.key();
    if (StartsWith(name, "blocks.")) {
      const int index = std::stoi(name.substr(7, name.find('.', 7) - 7));
      trainable = index >= first_trainable;
    } else if (StartsWith(name, "norm.")) {
      trainable = config_.norm_layer;
    }
    p.value().set_requires_grad(trainable);
  }
}

BackboneOutput DinoV2BackboneImpl::forward(const at::Tensor& x) {
  RECORD_USER_SCOPE("rim::dinov2");
  RIM_CHECK_EQ(x.dim(), 4) << "backbone input must be (B, 3, H, W), got " << x.sizes();
  const int64_t b = x.size(0), h = x.size(2), w = x.size(3);
  const int depth = model_->depth();
  const int frozen = depth - num_trainable_;
  at::Tensor tokens;
  {
    // The frozen part never builds a graph (the official wrapper runs it under no_grad and
    // detaches its output, prepare_tokens included).
    torch::NoGradGuard no_grad;
    tokens = model_->RunBlocks(model_->PrepareTokens(x), 0, frozen);
  }
  tokens = model_->RunBlocks(tokens.detach(), frozen, depth);
  if (config_.norm_layer) tokens = model_->Norm(tokens);
  const int64_t r = config_.model.num_register_tokens;
  const int64_t p = config_.model.patch_size;
  const int64_t c = tokens.size(2);
  BackboneOutput out;
  out.token = tokens.select(1, 0);
  out.features = tokens.slice(1, 1 + r).reshape({b, h / p, w / p, c}).permute({0, 3, 1, 2});
  return out;
}

// ---------------------------------------------------------------------------------------------
// Config

void VprModelConfig::Check() const {
  backbone.model.Check();
  aggregator.Check();
  RIM_CHECK_EQ(aggregator.num_channels, backbone.model.embed_dim)
      << "SALAD num_channels " << aggregator.num_channels << " != backbone width "
      << backbone.model.embed_dim;
}

VprModelConfig VprModelConfig::Paper() {
  VprModelConfig c;
  c.backbone.model = DinoV2Config::ViTB14();
  c.aggregator = SaladConfig::Paper(c.backbone.model.embed_dim);
  return c;
}

VprModelConfig VprModelConfig::Tiny() {
  VprModelConfig c;
  c.backbone.model = DinoV2Config::Tiny();
  c.backbone.num_trainable_blocks = 1;
  c.aggregator.num_channels = c.backbone.model.embed_dim;
  c.aggregator.num_clusters = 8;
  c.aggregator.cluster_dim = 16;
  c.aggregator.token_dim = 32;
  c.aggregator.hidden_dim = 64;
  return c;
}

VprModelConfig VprModelConfig::Preset(const std::string& name) {
  if (name == "paper" || name == "dino_salad") return Paper();
  if (name == "tiny") return Tiny();
  VprModelConfig c;
  c.backbone.model = DinoV2Config::Preset(name);
  c.aggregator = SaladConfig::Paper(c.backbone.model.embed_dim);
  return c;
}

nlohmann::json VprModelConfig::ToJson() const {
  return nlohmann::json{{"backbone",
                         {{"model", backbone.model.ToJson()},
                          {"num_trainable_blocks", backbone.num_trainable_blocks},
                          {"norm_layer", backbone.norm_layer}}},
                        {"aggregator", aggregator.ToJson()}};
}

VprModelConfig VprModelConfig::FromJson(const nlohmann::json& j) {
  VprModelConfig c;
  const auto& b = j.at("backbone");
  c.backbone.model = DinoV2Config::FromJson(b.at("model"));
  c.backbone.num_trainable_blocks = b.value("num_trainable_blocks", 4);
  c.backbone.norm_layer = b.value("norm_layer", true);
  c.aggregator = SaladConfig::FromJson(j.at("aggregator"));
  c.Check();
  return c;
}

namespace {

const at::Tensor& Need(const weights::TensorMap& state, const std::string& key) {
  const at::Tensor* t = state.Find(key);
  RIM_CHECK(t != nullptr) << "state dict has no '" << key << "' (" << state.size()
                          << " tensors): not a DINOv2/SALAD checkpoint?";
  return *t;
}

}  // namespace

DinoV2Config InferDinoV2Config(const weights::TensorMap& state, const std::string& prefix) {
  DinoV2Config c;
  const at::Tensor& cls = Need(state, prefix + "cls_token");
  RIM_CHECK_EQ(cls.dim(), 3) << prefix << "cls_token must be (1, 1, D), got " << cls.sizes();
  c.embed_dim = static_cast<int>(cls.size(2));
  c.num_heads = std::max(1, c.embed_dim / 64);
  const at::Tensor& proj = Need(state, prefix + "patch_embed.proj.weight");
  c.in_chans = static_cast<int>(proj.size(1));
  c.patch_size = static_cast<int>(proj.size(2));
  const int64_t positions = Need(state, prefix + "pos_embed").size(1) - 1;
  const int64_t grid = static_cast<int64_t>(std::llround(std::sqrt(double(positions))));
  RIM_CHECK(grid * grid == positions)
      << prefix << "pos_embed holds " << positions << " positions, not a square grid";
  c.img_size = static_cast<int>(grid) * c.patch_size;
  if (const at::Tensor* reg = state.Find(prefix + "register_tokens")) {
    c.num_register_tokens = static_cast<int>(reg->size(1));
  }
  int depth = 0;
  const std::string bp = prefix + "blocks.";
  for (const auto& name : state.Names()) {
    if (name.rfind(bp, 0) != 0) continue;
    const size_t dot = name.find('.', bp.size());
    depth = std::max(depth, std::stoi(name.substr(bp.size(), dot - bp.size())) + 1);
  }
  RIM_CHECK_GT(depth, 0) << "state dict has no " << bp << "* keys";
  c.depth = depth;
  const std::string b0 = bp + "0.";
  if (const at::Tensor* fc1 = state.Find(b0 + "mlp.fc1.weight")) {
    c.ffn_layer = "mlp";
    c.mlp_ratio = double(fc1->size(0)) / c.embed_dim;
  } else {
    const at::Tensor& w12 = Need(state, b0 + "mlp.w12.weight");
    c.ffn_layer = "swiglufused";
    // Hidden width h = (int(4D * 2/3) + 7) // 8 * 8 for the hub's mlp_ratio 4.
    c.mlp_ratio = 4.0;
    RIM_CHECK(c.FfnHiddenDim() * 2 == w12.size(0))
        << b0 << "mlp.w12.weight " << w12.sizes() << " does not match mlp_ratio 4";
  }
  c.init_values = state.Contains(b0 + "ls1.gamma") ? 1.0 : 0.0;
  c.qkv_bias = state.Contains(b0 + "attn.qkv.bias");
  c.proj_bias = state.Contains(b0 + "attn.proj.bias");
  c.ffn_bias = state.Contains(b0 + (c.ffn_layer == "mlp" ? "mlp.fc1.bias" : "mlp.w12.bias"));
  c.Check();
  return c;
}

VprModelConfig VprModelConfig::FromStateDict(const weights::TensorMap& state) {
  VprModelConfig c;
  c.backbone.model = InferDinoV2Config(state, "backbone.model.");
  SaladConfig& a = c.aggregator;
  const at::Tensor& s0 = Need(state, "aggregator.score.0.weight");
  a.num_channels = static_cast<int>(s0.size(1));
  a.hidden_dim = static_cast<int>(s0.size(0));
  a.num_clusters = static_cast<int>(Need(state, "aggregator.score.3.weight").size(0));
  a.cluster_dim = static_cast<int>(Need(state, "aggregator.cluster_features.3.weight").size(0));
  a.token_dim = static_cast<int>(Need(state, "aggregator.token_features.2.weight").size(0));
  c.Check();
  return c;
}

// ---------------------------------------------------------------------------------------------
// VPR model

VprModelImpl::VprModelImpl(const VprModelConfig& config) : config_(config) {
  config_.Check();
  backbone_ = register_module("backbone", DinoV2Backbone(config_.backbone));
  aggregator_ = register_module("aggregator", Salad(config_.aggregator));
}

at::Tensor VprModelImpl::forward(const at::Tensor& images) {
  BackboneOutput f = backbone_->forward(images);
  return aggregator_->forward(f.features, f.token);
}

VprOutputs VprModelImpl::ForwardWithDebug(const at::Tensor& images) {
  VprOutputs out;
  out.backbone = backbone_->forward(images);
  out.descriptor = aggregator_->forward(out.backbone.features, out.backbone.token);
  return out;
}

}  // namespace rim::nets
