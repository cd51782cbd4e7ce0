// DINOv2 vision transformer (Oquab et al., 2023) as used by SALAD (paper Sec. 3.3) and the
// DeDoDe-G teacher (Sec. 3.4): ViT-S/B/L/g with 14-pixel patches, LayerScale, exact GELU and
// LayerNorm eps 1e-6.
//
// Parameter names equal the official state_dict keys (`cls_token`, `pos_embed`, `mask_token`,
// `patch_embed.proj.*`, `blocks.N.{norm1,attn.qkv,attn.proj,ls1.gamma,norm2,mlp.fc1,mlp.fc2,
// ls2.gamma}`, `norm.*`), in the same order, so `dinov2_vit*14_pretrain.pth` loads by name.
//
// Positional embeddings follow the official 2024-02 interpolation: the 37x37 grid (img_size 518)
// is used as is for a square 518x518 input; otherwise the patch part is resized bicubically
// (align_corners false, no antialias) with scale_factor ((H/14 + 0.1)/37, (W/14 + 0.1)/37), NOT
// with an output size — the kernel maps output pixel i to (i + 0.5) / scale - 0.5 with that
// scale, which differs from size= by O(1) in the values.
#pragma once

#include <torch/nn/module.h>
#include <torch/nn/modules/container/modulelist.h>
#include <torch/nn/modules/conv.h>
#include <torch/nn/modules/linear.h>
#include <torch/nn/modules/normalization.h>
#include <torch/nn/pimpl.h>

#include <nlohmann/json_fwd.hpp>
#include <string>
#include <vector>

namespace rim::nets {

// Constructor arguments of the official DinoVisionTransformer (names as in its kwargs).
struct DinoV2Config {
  int img_size = 518;               // training resolution; pos_embed holds (img_size/patch)^2 + 1
  int patch_size = 14;              // patch side in pixels
  int in_chans = 3;                 // input channels
  int embed_dim = 768;              // token width D
  int depth = 12;                   // number of transformer blocks
  int num_heads = 12;               // attention heads (D must be divisible)
  double mlp_ratio = 4.0;           // FFN hidden width = D * mlp_ratio (before SwiGLU's 2/3 rule)
  bool qkv_bias = true;             // bias in attn.qkv
  bool proj_bias = true;            // bias in attn.proj
  bool ffn_bias = true;             // biases in the FFN
  double init_values = 1.0;         // LayerScale init; <= 0 means no LayerScale (no ls1/ls2 keys)
  std::string ffn_layer = "mlp";    // "mlp" (fc1-GELU-fc2) or "swiglufused" (ViT-g: w12, w3)
  int num_register_tokens = 0;      // register tokens (the *_reg models); 0 for the paper models
  double interpolate_offset = 0.1;  // the 0.1 kludge of the official interpolation
  bool interpolate_antialias = false;  // antialias flag of the official interpolation
  double layer_norm_eps = 1e-6;        // every LayerNorm

  // Throws rim::Error on inconsistent values.
  void Check() const;
  // Side of the positional-embedding grid (37 for 518 / 14).
  int GridSize() const { return img_size / patch_size; }
  // FFN hidden width as the official layers compute it.
  int FfnHiddenDim() const;

  // The hub models: dinov2_vits14, dinov2_vitb14, dinov2_vitl14, dinov2_vitg14.
  static DinoV2Config ViTS14();
  static DinoV2Config ViTB14();
  static DinoV2Config ViTL14();
  static DinoV2Config ViTG14();
  // Small test configuration (embed_dim 64, depth 2, 2 heads, img_size 224).
  static DinoV2Config Tiny();
  // "vits14", "vitb14", "vitl14", "vitg14" (with or without the "dinov2_" prefix), "tiny".
  static DinoV2Config Preset(const std::string& name);

  // The official kwargs object (e.g. case.json config.model.args); unknown keys are an error,
  // missing keys keep the defaults above (those of the official class, img_size 518 aside).
  static DinoV2Config FromJson(const nlohmann::json& args);
  nlohmann::json ToJson() const;
};

// patch_embed: Conv2d(in_chans, D, patch, stride patch), flattened to (B, N, D), N = H/p * W/p
// in row-major (h, w) order.
class PatchEmbedImpl : public torch::nn::Module {
 public:
  PatchEmbedImpl(int in_chans, int embed_dim, int patch_size);
  // x: (B, C, H, W) with H, W multiples of the patch size (rim::Error otherwise).
  at::Tensor forward(const at::Tensor& x);
  int patch_size() const { return patch_size_; }

 private:
  int patch_size_;
  torch::nn::Conv2d proj_{nullptr};
};
TORCH_MODULE(PatchEmbed);

// Multi-head self-attention: softmax((q * head_dim^-0.5) @ k^T) @ v, then proj.
class AttentionImpl : public torch::nn::Module {
 public:
  AttentionImpl(int dim, int num_heads, bool qkv_bias, bool proj_bias);
  at::Tensor forward(const at::Tensor& x);  // (B, N, D) -> (B, N, D)

 private:
  int num_heads_;
  double scale_;
  torch::nn::Linear qkv_{nullptr}, proj_{nullptr};
};
TORCH_MODULE(Attention);

// fc1 -> exact (erf) GELU -> fc2.
class MlpImpl : public torch::nn::Module {
 public:
  MlpImpl(int dim, int hidden, bool bias);
  at::Tensor forward(const at::Tensor& x);

 private:
  torch::nn::Linear fc1_{nullptr}, fc2_{nullptr};
};
TORCH_MODULE(Mlp);

// SwiGLU FFN of ViT-g (SwiGLUFFNFused): x12 = w12(x); (x1, x2) = chunk(x12); w3(silu(x1) * x2).
class SwiGluFfnImpl : public torch::nn::Module {
 public:
  SwiGluFfnImpl(int dim, int hidden, bool bias);
  at::Tensor forward(const at::Tensor& x);

 private:
  torch::nn::Linear w12_{nullptr}, w3_{nullptr};
};
TORCH_MODULE(SwiGluFfn);

// LayerScale: x * gamma (per channel).
class LayerScaleImpl : public torch::nn::Module {
 public:
  LayerScaleImpl(int dim, double init_values);
  at::Tensor forward(const at::Tensor& x);

 private:
  at::Tensor gamma_;
};
TORCH_MODULE(LayerScale);

// Pre-norm block: x = x + ls1(attn(norm1(x))); x = x + ls2(mlp(norm2(x))).
class BlockImpl : public torch::nn::Module {
 public:
  explicit BlockImpl(const DinoV2Config& config);
  at::Tensor forward(const at::Tensor& x);

 private:
  torch::nn::LayerNorm norm1_{nullptr}, norm2_{nullptr};
  Attention attn_{nullptr};
  LayerScale ls1_{nullptr}, ls2_{nullptr};  // null without LayerScale
  Mlp mlp_{nullptr};                        // ffn_layer "mlp"
  SwiGluFfn swiglu_{nullptr};               // ffn_layer "swiglufused" (registered as "mlp")
};
TORCH_MODULE(Block);

// What forward_features returns (the official dict), token order cls, registers, patches (h, w).
struct DinoV2Features {
  at::Tensor x_norm_clstoken;     // (B, D)
  at::Tensor x_norm_regtokens;    // (B, R, D), R = num_register_tokens (may be 0)
  at::Tensor x_norm_patchtokens;  // (B, N, D)
  at::Tensor x_prenorm;           // (B, 1 + R + N, D) output of the last block
};

class DinoVisionTransformerImpl : public torch::nn::Module {
 public:
  explicit DinoVisionTransformerImpl(const DinoV2Config& config);

  // prepare_tokens_with_masks without masks: patch embedding, cls token, interpolated positional
  // embedding, then register tokens. x: (B, in_chans, H, W), H and W multiples of 14.
  at::Tensor PrepareTokens(const at::Tensor& x);
  // Positional embedding (1, 1 + N, D) for an H x W input (see the header comment).
  at::Tensor InterpolatePosEncoding(int64_t num_tokens, int64_t height, int64_t width);
  // Runs blocks [begin, end) on tokens.
  at::Tensor RunBlocks(at::Tensor tokens, int begin, int end);
  // Final LayerNorm.
  at::Tensor Norm(const at::Tensor& tokens) { return norm_->forward(tokens); }
  DinoV2Features ForwardFeatures(const at::Tensor& x);
  // forward(): the normalised cls token (the hub model has an Identity head).
  at::Tensor forward(const at::Tensor& x) { return ForwardFeatures(x).x_norm_clstoken; }

  const DinoV2Config& config() const { return config_; }
  int depth() const { return config_.depth; }
  Block block(int i) const;
  PatchEmbed patch_embed() const { return patch_embed_; }
  torch::nn::LayerNorm norm() const { return norm_; }
  at::Tensor cls_token() const { return cls_token_; }
  at::Tensor pos_embed() const { return pos_embed_; }
  at::Tensor mask_token() const { return mask_token_; }
  at::Tensor register_tokens() const { return register_tokens_; }

 private:
  DinoV2Config config_;
  at::Tensor cls_token_, pos_embed_, register_tokens_, mask_token_;
  PatchEmbed patch_embed_{nullptr};
  torch::nn::ModuleList blocks_{nullptr};
  torch::nn::LayerNorm norm_{nullptr};
};
TORCH_MODULE(DinoVisionTransformer);

// Official random initialisation is not needed for inference; this fills parameters with the
// timm-like scheme (trunc-normal 0.02 linears, zero biases, pos_embed 0.02, cls 1e-6) so that a
// randomly initialised model produces finite, non-degenerate outputs (benchmarks, smoke tests).
void InitDinoV2Weights(DinoVisionTransformer& model);

}  // namespace rim::nets
