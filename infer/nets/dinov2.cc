#include "infer/nets/dinov2.h"

#include <ATen/record_function.h>

#include <torch/torch.h>

#include <cmath>
#include <nlohmann/json.hpp>
#include <set>

#include "data/core/check.h"
#include "data/core/strings.h"

namespace rim::nets {

namespace F = torch::nn::functional;

// ---------------------------------------------------------------------------------------------
// Config

void DinoV2Config::Check() const {
  RIM_CHECK(patch_size > 0 && img_size > 0 && img_size % patch_size == 0)
      << "DINOv2 img_size " << img_size << " must be a positive multiple of patch_size "
      << patch_size;
  RIM_CHECK_GT(in_chans, 0) << "DINOv2 in_chans must be positive";
  RIM_CHECK(embed_dim > 0 && num_heads > 0 && embed_dim % num_heads == 0)
      << "DINOv2 embed_dim " << embed_dim << " must be divisible by num_heads " << num_heads;
  RIM_CHECK_GT(depth, 0) << "DINOv2 depth must be positive";
  RIM_CHECK_GT(mlp_ratio, 0) << "DINOv2 mlp_ratio must be positive";
  // Upper bounds far above every official model (ViT-g/14: depth 40, width 1536): a config of
  // depth 100000 in a file's metadata is refused before anything is built.
  RIM_CHECK(depth <= 256 && embed_dim <= 16384 && num_heads <= 256 && img_size <= 8192 &&
            patch_size <= 256 && in_chans <= 64 && mlp_ratio <= 64)
      << "DINOv2 config out of range (depth " << depth << " <= 256, embed_dim " << embed_dim
      << " <= 16384, num_heads " << num_heads << " <= 256, img_size " << img_size
      << " <= 8192, patch_size " << patch_size << " <= 256, in_chans " << in_chans
      << " <= 64, mlp_ratio " << mlp_ratio << " <= 64)";
  RIM_CHECK(ffn_layer == "mlp" || ffn_layer == "swiglufused" || ffn_layer == "swiglu")
      << "DINOv2 ffn_layer '" << ffn_layer
      << "' is not supported (expected mlp, swiglufused or swiglu)";
  RIM_CHECK_GE(num_register_tokens, 0) << "DINOv2 num_register_tokens must be >= 0";
  RIM_CHECK_GE(interpolate_offset, 0) << "DINOv2 interpolate_offset must be >= 0";
  RIM_CHECK_GT(layer_norm_eps, 0) << "DINOv2 layer_norm_eps must be positive";
}

int DinoV2Config::FfnHiddenDim() const {
  const int hidden = static_cast<int>(embed_dim * mlp_ratio);
  if (ffn_layer == "mlp") return hidden;
  return (static_cast<int>(hidden * 2.0 / 3.0) + 7) / 8 * 8;  // SwiGLUFFNFused
}

DinoV2Config DinoV2Config::ViTS14() {
  DinoV2Config c;
  c.embed_dim = 384;
  c.depth = 12;
  c.num_heads = 6;
  return c;
}
DinoV2Config DinoV2Config::ViTB14() { return DinoV2Config(); }
DinoV2Config DinoV2Config::ViTL14() {
  DinoV2Config c;
  c.embed_dim = 1024;
  c.depth = 24;
  c.num_heads = 16;
  return c;
}
DinoV2Config DinoV2Config::ViTG14() {
  DinoV2Config c;
  c.embed_dim = 1536;
  c.depth = 40;
  c.num_heads = 24;
  c.ffn_layer = "swiglufused";
  return c;
}
DinoV2Config DinoV2Config::Tiny() {
  DinoV2Config c;
  c.img_size = 224;
  c.embed_dim = 64;
  c.depth = 2;
  c.num_heads = 2;
  return c;
}

DinoV2Config DinoV2Config::Preset(const std::string& name) {
  std::string n = name;
  if (StartsWith(n, "dinov2_")) n = n.substr(7);
  if (n == "vits14") return ViTS14();
  if (n == "vitb14") return ViTB14();
  if (n == "vitl14") return ViTL14();
  if (n == "vitg14") return ViTG14();
  if (n == "tiny") return Tiny();
  RIM_FAIL() << "unknown DINOv2 model '" << name
             << "' (expected vits14, vitb14, vitl14, vitg14 or tiny)";
  return {};
}

DinoV2Config DinoV2Config::FromJson(const nlohmann::json& args) {
  RIM_CHECK(args.is_object()) << "DINOv2 config must be a JSON object, got " << args.dump();
  DinoV2Config c;
  // The official class takes img_size 224 by default; the hub models and fixtures pass 518.
  static const std::set<std::string> kIgnored = {"drop_path_rate", "drop_path_uniform",
                                                 "block_chunks"};
  for (auto it = args.begin(); it != args.end(); ++it) {
    const std::string& k = it.key();
    const auto& v = it.value();
    if (k == "img_size")
      c.img_size = v.get<int>();
    else if (k == "patch_size")
      c.patch_size = v.get<int>();
    else if (k == "in_chans")
      c.in_chans = v.get<int>();
    else if (k == "embed_dim")
      c.embed_dim = v.get<int>();
    else if (k == "depth")
      c.depth = v.get<int>();
    else if (k == "num_heads")
      c.num_heads = v.get<int>();
    else if (k == "mlp_ratio")
      c.mlp_ratio = v.get<double>();
    else if (k == "qkv_bias")
      c.qkv_bias = v.get<bool>();
    else if (k == "proj_bias")
      c.proj_bias = v.get<bool>();
    else if (k == "ffn_bias")
      c.ffn_bias = v.get<bool>();
    else if (k == "init_values")
      c.init_values = v.is_null() ? 0.0 : v.get<double>();
    else if (k == "ffn_layer")
      c.ffn_layer = v.get<std::string>();
    else if (k == "num_register_tokens")
      c.num_register_tokens = v.get<int>();
    else if (k == "interpolate_offset")
      c.interpolate_offset = v.get<double>();
    else if (k == "interpolate_antialias")
      c.interpolate_antialias = v.get<bool>();
    else if (k == "layer_norm_eps")
      c.layer_norm_eps = v.get<double>();
    else if (kIgnored.count(k)) {
      // Stochastic depth is a training regulariser (identity at inference). block_chunks only
      // regroups blocks in the official code: chunked checkpoints (blocks.C.N) are refused.
      if (k == "block_chunks") {
        RIM_CHECK(v.get<int>() == 0) << "DINOv2 block_chunks " << v.get<int>()
                                     << " is not supported (keys would be blocks.<chunk>.<i>)";
      }
    } else {
      RIM_FAIL() << "unknown DINOv2 config key '" << k << "'";
    }
  }
  c.Check();
  return c;
}

nlohmann::json DinoV2Config::ToJson() const {
  return nlohmann::json{{"img_size", img_size},
                        {"patch_size", patch_size},
                        {"in_chans", in_chans},
                        {"embed_dim", embed_dim},
                        {"depth", depth},
                        {"num_heads", num_heads},
                        {"mlp_ratio", mlp_ratio},
                        {"qkv_bias", qkv_bias},
                        {"proj_bias", proj_bias},
                        {"ffn_bias", ffn_bias},
                        {"init_values", init_values},
                        {"ffn_layer", ffn_layer},
                        {"num_register_tokens", num_register_tokens},
                        {"interpolate_offset", interpolate_offset},
                        {"interpolate_antialias", interpolate_antialias},
                        {"layer_norm_eps", layer_norm_eps}};
}

// ---------------------------------------------------------------------------------------------
// Layers

PatchEmbedImpl::PatchEmbedImpl(int in_chans, int embed_dim, int patch_size)
    : patch_size_(patch_size) {
  proj_ = register_module(
      "proj", torch::nn::Conv2d(
                  torch::nn::Conv2dOptions(in_chans, embed_dim, patch_size).stride(patch_size)));
}

at::Tensor PatchEmbedImpl::forward(const at::Tensor& x) {
  RECORD_USER_SCOPE("rim::patch_embed");
  RIM_CHECK_EQ(x.dim(), 4) << "DINOv2 input must be (B, C, H, W), got " << x.sizes();
  const int64_t h = x.size(2), w = x.size(3);
  RIM_CHECK(h > 0 && w > 0 && h % patch_size_ == 0 && w % patch_size_ == 0)
      << "DINOv2 input sides must be positive multiples of the patch size " << patch_size_
      << ", got " << h << "x" << w;
  RIM_CHECK(x.size(1) == proj_->options.in_channels())
      << "DINOv2 expects " << proj_->options.in_channels() << " input channels, got " << x.size(1);
  return proj_->forward(x).flatten(2).transpose(1, 2);
}

AttentionImpl::AttentionImpl(int dim, int num_heads, bool qkv_bias, bool proj_bias)
    : num_heads_(num_heads), scale_(std::pow(double(dim / num_heads), -0.5)) {
  qkv_ = register_module("qkv",
                         torch::nn::Linear(torch::nn::LinearOptions(dim, 3 * dim).bias(qkv_bias)));
  proj_ = register_module("proj",
                          torch::nn::Linear(torch::nn::LinearOptions(dim, dim).bias(proj_bias)));
}

at::Tensor AttentionImpl::forward(const at::Tensor& x) {
  RECORD_USER_SCOPE("rim::attention");
  const int64_t b = x.size(0), n = x.size(1), c = x.size(2);
  at::Tensor qkv =
      qkv_->forward(x).reshape({b, n, 3, num_heads_, c / num_heads_}).permute({2, 0, 3, 1, 4});
  at::Tensor q = qkv[0] * scale_;
  at::Tensor attn = at::matmul(q, qkv[1].transpose(-2, -1));
  attn = attn.softmax(-1);
  at::Tensor out = at::matmul(attn, qkv[2]).transpose(1, 2).reshape({b, n, c});
  return proj_->forward(out);
}

MlpImpl::MlpImpl(int dim, int hidden, bool bias) {
  fc1_ =
      register_module("fc1", torch::nn::Linear(torch::nn::LinearOptions(dim, hidden).bias(bias)));
  fc2_ =
      register_module("fc2", torch::nn::Linear(torch::nn::LinearOptions(hidden, dim).bias(bias)));
}

at::Tensor MlpImpl::forward(const at::Tensor& x) {
  RECORD_USER_SCOPE("rim::mlp");
  at::Tensor h = fc1_->forward(x);
  // In place when no gradient is needed (exact erf GELU either way).
  h = (at::GradMode::is_enabled() && h.requires_grad()) ? at::gelu(h) : at::gelu_(h);
  return fc2_->forward(h);
}

SwiGluFfnImpl::SwiGluFfnImpl(int dim, int hidden, bool bias) {
  w12_ = register_module("w12",
                         torch::nn::Linear(torch::nn::LinearOptions(dim, 2 * hidden).bias(bias)));
  w3_ = register_module("w3", torch::nn::Linear(torch::nn::LinearOptions(hidden, dim).bias(bias)));
}

at::Tensor SwiGluFfnImpl::forward(const at::Tensor& x) {
  RECORD_USER_SCOPE("rim::mlp");
  auto halves = w12_->forward(x).chunk(2, -1);
  return w3_->forward(at::silu(halves[0]) * halves[1]);
}

LayerScaleImpl::LayerScaleImpl(int dim, double init_values) {
  gamma_ = register_parameter("gamma", torch::full({dim}, init_values));
}

at::Tensor LayerScaleImpl::forward(const at::Tensor& x) { return x * gamma_; }

BlockImpl::BlockImpl(const DinoV2Config& c) {
  const auto ln = [&] {
    return torch::nn::LayerNorm(torch::nn::LayerNormOptions({c.embed_dim}).eps(c.layer_norm_eps));
  };
  norm1_ = register_module("norm1", ln());
  attn_ = register_module("attn", Attention(c.embed_dim, c.num_heads, c.qkv_bias, c.proj_bias));
  if (c.init_values > 0) ls1_ = register_module("ls1", LayerScale(c.embed_dim, c.init_values));
  norm2_ = register_module("norm2", ln());
  if (c.ffn_layer == "mlp") {
    mlp_ = register_module("mlp", Mlp(c.embed_dim, c.FfnHiddenDim(), c.ffn_bias));
  } else {
    swiglu_ = register_module("mlp", SwiGluFfn(c.embed_dim, c.FfnHiddenDim(), c.ffn_bias));
  }
  if (c.init_values > 0) ls2_ = register_module("ls2", LayerScale(c.embed_dim, c.init_values));
}

at::Tensor BlockImpl::forward(const at::Tensor& x) {
  at::Tensor y = attn_->forward(norm1_->forward(x));
  if (ls1_) y = ls1_->forward(y);
  at::Tensor h = x + y;
  at::Tensor n2 = norm2_->forward(h);
  y = mlp_ ? mlp_->forward(n2) : swiglu_->forward(n2);
  if (ls2_) y = ls2_->forward(y);
  return h + y;
}

// ---------------------------------------------------------------------------------------------
// Vision transformer

DinoVisionTransformerImpl::DinoVisionTransformerImpl(const DinoV2Config& config) : config_(config) {
  config_.Check();
  const int d = config_.embed_dim;
  const int grid = config_.GridSize();
  cls_token_ = register_parameter("cls_token", torch::zeros({1, 1, d}));
  pos_embed_ = register_parameter("pos_embed", torch::zeros({1, grid * grid + 1, d}));
  if (config_.num_register_tokens > 0) {
    register_tokens_ =
        register_parameter("register_tokens", torch::zeros({1, config_.num_register_tokens, d}));
  }
  mask_token_ = register_parameter("mask_token", torch::zeros({1, d}));
  patch_embed_ =
      register_module("patch_embed", PatchEmbed(config_.in_chans, d, config_.patch_size));
  blocks_ = register_module("blocks", torch::nn::ModuleList());
  for (int i = 0; i < config_.depth; ++i) blocks_->push_back(Block(config_));
  norm_ = register_module(
      "norm", torch::nn::LayerNorm(torch::nn::LayerNormOptions({d}).eps(config_.layer_norm_eps)));
}

Block DinoVisionTransformerImpl::block(int i) const {
  RIM_CHECK(i >= 0 && i < config_.depth)
      << "block index " << i << " out of range [0, " << config_.depth << ")";
  return Block(blocks_->ptr<BlockImpl>(i));
}

at::Tensor DinoVisionTransformerImpl::InterpolatePosEncoding(int64_t num_tokens, int64_t height,
                                                             int64_t width) {
  const int64_t npatch = num_tokens - 1;
  const int64_t n = pos_embed_.size(1) - 1;
  if (npatch == n && height == width) return pos_embed_;
  const auto previous_dtype = pos_embed_.scalar_type();
  at::Tensor pos = pos_embed_.to(at::kFloat);
  at::Tensor class_pos = pos.select(1, 0);  // (1, D)
  at::Tensor patch_pos = pos.slice(1, 1);   // (1, M*M, D)
  const int64_t dim = pos.size(2);
  const int64_t h0 = height / config_.patch_size;
  const int64_t w0 = width / config_.patch_size;
  const int64_t m = static_cast<int64_t>(std::sqrt(static_cast<double>(n)));
  RIM_CHECK(m * m == n) << "pos_embed holds " << n << " patch positions, not a square grid";
  auto options = F::InterpolateFuncOptions()
                     .mode(torch::kBicubic)
                     .align_corners(false)
                     .antialias(config_.interpolate_antialias);
  if (config_.interpolate_offset > 0) {
    // Official kludge: scale_factor (not size), so the kernel uses exactly this scale.
    const double sx =
        (static_cast<double>(h0) + config_.interpolate_offset) / static_cast<double>(m);
    const double sy =
        (static_cast<double>(w0) + config_.interpolate_offset) / static_cast<double>(m);
    options.scale_factor(std::vector<double>{sx, sy}).recompute_scale_factor(false);
  } else {
    options.size(std::vector<int64_t>{h0, w0});
  }
  at::Tensor grid =
      F::interpolate(patch_pos.reshape({1, m, m, dim}).permute({0, 3, 1, 2}), options);
  RIM_CHECK(grid.size(2) == h0 && grid.size(3) == w0)
      << "positional-embedding interpolation gave " << grid.sizes() << " for a " << h0 << "x" << w0
      << " patch grid";
  grid = grid.permute({0, 2, 3, 1}).reshape({1, h0 * w0, dim});
  return torch::cat({class_pos.unsqueeze(0), grid}, 1).to(previous_dtype);
}

at::Tensor DinoVisionTransformerImpl::PrepareTokens(const at::Tensor& x) {
  at::Tensor tokens = patch_embed_->forward(x);
  const int64_t b = tokens.size(0);
  tokens = torch::cat({cls_token_.expand({b, -1, -1}).to(tokens.scalar_type()), tokens}, 1);
  tokens = tokens + InterpolatePosEncoding(tokens.size(1), x.size(2), x.size(3));
  if (register_tokens_.defined()) {
    tokens = torch::cat(
        {tokens.slice(1, 0, 1), register_tokens_.expand({b, -1, -1}), tokens.slice(1, 1)}, 1);
  }
  return tokens;
}

at::Tensor DinoVisionTransformerImpl::RunBlocks(at::Tensor tokens, int begin, int end) {
  RIM_CHECK(0 <= begin && begin <= end && end <= config_.depth)
      << "block range [" << begin << ", " << end << ") outside [0, " << config_.depth << "]";
  for (int i = begin; i < end; ++i) tokens = blocks_->ptr<BlockImpl>(i)->forward(tokens);
  return tokens;
}

DinoV2Features DinoVisionTransformerImpl::ForwardFeatures(const at::Tensor& x) {
  at::Tensor tokens = RunBlocks(PrepareTokens(x), 0, config_.depth);
  at::Tensor normed = norm_->forward(tokens);
  const int64_t r = config_.num_register_tokens;
  DinoV2Features out;
  out.x_norm_clstoken = normed.select(1, 0);
  out.x_norm_regtokens = normed.slice(1, 1, 1 + r);
  out.x_norm_patchtokens = normed.slice(1, 1 + r);
  out.x_prenorm = tokens;
  return out;
}

void InitDinoV2Weights(DinoVisionTransformer& model) {
  torch::NoGradGuard no_grad;
  for (auto& p : model->named_parameters()) {
    const std::string& name = p.key();
    at::Tensor t = p.value();
    auto ends_with = [&](const std::string& s) {
      return name.size() >= s.size() && name.compare(name.size() - s.size(), s.size(), s) == 0;
    };
    if (name == "pos_embed") {
      t.normal_(0.0, 0.02).clamp_(-0.04, 0.04);
    } else if (name == "cls_token" || name == "register_tokens") {
      t.normal_(0.0, 1e-6);
    } else if (name == "mask_token" || ends_with(".bias")) {
      t.zero_();
    } else if (ends_with(".gamma")) {
      t.fill_(model->config().init_values);
    } else if (t.dim() >= 2) {
      t.normal_(0.0, 0.02).clamp_(-0.04, 0.04);
    } else {
      t.fill_(1.0);  // LayerNorm weights
    }
  }
}

}  // namespace rim::nets
