// The SALAD retriever (paper Sec. 3.3): DINOv2 backbone wrapper + SALAD aggregator, the
// VPRModel of serizba/salad whose state_dict keys are `backbone.model.*` (the DINOv2 ViT) and
// `aggregator.*` (SALAD), so `dino_salad.ckpt` loads by name without conversion.
#pragma once

#include <torch/nn/module.h>
#include <torch/nn/pimpl.h>

#include <nlohmann/json_fwd.hpp>
#include <string>

#include "infer/nets/dinov2.h"
#include "infer/nets/salad.h"
#include "infer/weights/tensor_map.h"

namespace rim::nets {

// models.backbones.dinov2.DINOv2 arguments plus the ViT it wraps.
struct DinoV2BackboneConfig {
  DinoV2Config model;            // the wrapped ViT
  int num_trainable_blocks = 4;  // last blocks that train (requires_grad); clamped to [0, depth]
  bool norm_layer = true;        // apply the ViT's final norm to all tokens
};

struct BackboneOutput {
  at::Tensor features;  // (B, D, H/14, W/14) patch tokens, channels first
  at::Tensor token;     // (B, D) cls token
};

// SALAD's backbone wrapper: prepare_tokens, the frozen blocks without autograd, the trainable
// last blocks, the final norm on all tokens; cls token and patch tokens reshaped to B x D x h x w.
class DinoV2BackboneImpl : public torch::nn::Module {
 public:
  explicit DinoV2BackboneImpl(const DinoV2BackboneConfig& config);
  BackboneOutput forward(const at::Tensor& x);

  // Marks the last `n` blocks and the final norm trainable, everything before frozen
  // (requires_grad false). Unlike Python's blocks[-0:], n = 0 freezes all blocks.
  void SetTrainableBlocks(int n);
  int num_trainable_blocks() const { return num_trainable_; }
  DinoVisionTransformer model() const { return model_; }
  const DinoV2BackboneConfig& config() const { return config_; }

 private:
  DinoV2BackboneConfig config_;
  int num_trainable_ = 0;
  DinoVisionTransformer model_{nullptr};
};
TORCH_MODULE(DinoV2Backbone);

struct VprModelConfig {
  DinoV2BackboneConfig backbone;
  SaladConfig aggregator;

  void Check() const;  // aggregator.num_channels == backbone width, ...
  // dino_salad: ViT-B/14 (518 grid), 4 trainable blocks, SALAD 768 -> 8448.
  static VprModelConfig Paper();
  // Tiny ViT (64 wide, 2 blocks) + SALAD with small clusters, for tests and smoke runs.
  static VprModelConfig Tiny();
  // "paper" / "dino_salad" / "vitb14" (etc., a DINOv2 preset with paper SALAD), or "tiny".
  static VprModelConfig Preset(const std::string& name);

  // Shapes of a dino_salad-style state dict (backbone.model.*, aggregator.*): width from
  // cls_token, depth from the block indices, heads = width / 64 (as in every DINOv2 model),
  // grid from pos_embed, FFN kind and ratio from the mlp weights, SALAD sizes from its layers.
  static VprModelConfig FromStateDict(const weights::TensorMap& state);

  nlohmann::json ToJson() const;
  static VprModelConfig FromJson(const nlohmann::json& j);
};

struct VprOutputs {
  at::Tensor descriptor;  // (B, 8448) L2-normalised
  BackboneOutput backbone;
};

class VprModelImpl : public torch::nn::Module {
 public:
  explicit VprModelImpl(const VprModelConfig& config);
  at::Tensor forward(const at::Tensor& images);  // (B, 3, H, W) normalised -> (B, dim)
  VprOutputs ForwardWithDebug(const at::Tensor& images);

  const VprModelConfig& config() const { return config_; }
  DinoV2Backbone backbone() const { return backbone_; }
  Salad aggregator() const { return aggregator_; }

 private:
  VprModelConfig config_;
  DinoV2Backbone backbone_{nullptr};
  Salad aggregator_{nullptr};
};
TORCH_MODULE(VprModel);

// DINOv2 config from the keys/shapes of a ViT state dict whose keys start with `prefix`.
DinoV2Config InferDinoV2Config(const weights::TensorMap& state, const std::string& prefix = "");

}  // namespace rim::nets
