#include "infer/export/onnx_rim.h"

#include <torch/torch.h>
#include <torch/version.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <map>
#include <nlohmann/json.hpp>

#include "data/core/check.h"
#include "infer/core/image.h"

#ifndef RIM_VERSION_STR
#define RIM_VERSION_STR "unknown"
#endif

namespace rim::deploy {
namespace {

using A = OnnxAttr;
constexpr int64_t kEnd = std::numeric_limits<int64_t>::max();

// A module's parameters and buffers by their state_dict names.
class Params {
 public:
  Params(const torch::nn::Module& m, std::string what) : what_(std::move(what)) {
    for (const auto& p : m.named_parameters(true)) map_[p.key()] = p.value();
    for (const auto& b : m.named_buffers(true)) map_[b.key()] = b.value();
    for (const auto& s : m.named_modules("", false)) modules_[s.key()] = s.value();
  }
  at::Tensor operator()(const std::string& name) const {
    auto it = map_.find(name);
    RIM_CHECK(it != map_.end()) << "ONNX export: the " << what_ << " has no tensor '" << name
                                << "'";
    return it->second.detach().to(at::kFloat);
  }
  bool Has(const std::string& name) const { return map_.count(name) > 0; }
  // eps of the BatchNorm2d registered as `name`.
  double BatchNormEps(const std::string& name) const {
    auto it = modules_.find(name);
    RIM_CHECK(it != modules_.end())
        << "ONNX export: the " << what_ << " has no module '" << name << "'";
    const auto* bn = dynamic_cast<const torch::nn::BatchNorm2dImpl*>(it->second.get());
    RIM_CHECK(bn != nullptr) << "ONNX export: " << what_ << " module '" << name
                             << "' is not a BatchNorm2d (only conv + BatchNorm pairs are folded)";
    return bn->options.eps();
  }

 private:
  std::string what_;
  std::map<std::string, at::Tensor> map_;
  std::map<std::string, std::shared_ptr<torch::nn::Module>> modules_;
};

std::string Slice(OnnxGraph& g, const std::string& x, int64_t axis, int64_t begin, int64_t end) {
  return g.Op("Slice", {x, g.Ints({begin}), g.Ints({end}), g.Ints({axis})});
}

std::string Reshape(OnnxGraph& g, const std::string& x, const std::vector<int64_t>& shape) {
  return g.Op("Reshape", {x, g.Ints(shape)});
}

std::string Transpose(OnnxGraph& g, const std::string& x, const std::vector<int64_t>& perm) {
  return g.Op("Transpose", {x}, {A::Ints("perm", perm)});
}

// x @ w^T + b (torch's linear), x (..., in).
std::string Linear(OnnxGraph& g, const at::Tensor& w, const at::Tensor& b, const std::string& x,
                   const std::string& hint) {
  std::string y = g.Op("MatMul", {x, g.Weight(w.t().contiguous(), hint + ".weight")}, {}, hint);
  if (b.defined()) y = g.Op("Add", {y, g.Weight(b, hint + ".bias")});
  return y;
}

std::string LinearP(OnnxGraph& g, const Params& P, const std::string& name, const std::string& x) {
  const at::Tensor b = P.Has(name + ".bias") ? P(name + ".bias") : at::Tensor();
  return Linear(g, P(name + ".weight").flatten(1), b, x, name);
}

std::string Conv(OnnxGraph& g, const at::Tensor& w, const at::Tensor& b, const std::string& x,
                 int64_t stride, int64_t pad, int64_t groups, const std::string& hint) {
  std::vector<std::string> inputs = {x, g.Weight(w, hint + ".weight")};
  if (b.defined()) inputs.push_back(g.Weight(b, hint + ".bias"));
  return g.Op("Conv", inputs,
              {A::Ints("kernel_shape", {w.size(2), w.size(3)}),
               A::Ints("strides", {stride, stride}), A::Ints("pads", {pad, pad, pad, pad}),
               A::Ints("dilations", {1, 1}), A::Int("group", groups)},
              hint);
}

// Conv `conv` (weight, optional bias) followed by BatchNorm `bn` (eval statistics), folded as
// VggFeaturesImpl::FoldBatchNorm does: scale = gamma / sqrt(var + eps).
std::string FoldedConv(OnnxGraph& g, const Params& P, const std::string& conv,
                       const std::string& bn, const std::string& x, int64_t stride, int64_t pad,
                       int64_t groups) {
  at::Tensor w = P(conv + ".weight");
  at::Tensor b = P.Has(conv + ".bias") ? P(conv + ".bias") : torch::zeros({w.size(0)});
  const at::Tensor scale =
      P(bn + ".weight") / torch::sqrt(P(bn + ".running_var") + P.BatchNormEps(bn));
  w = w * scale.view({-1, 1, 1, 1});
  b = (b - P(bn + ".running_mean")) * scale + P(bn + ".bias");
  return Conv(g, w, b, x, stride, pad, groups, conv);
}

std::string PlainConv(OnnxGraph& g, const Params& P, const std::string& conv, const std::string& x,
                      int64_t stride, int64_t pad, int64_t groups) {
  const at::Tensor b = P.Has(conv + ".bias") ? P(conv + ".bias") : at::Tensor();
  return Conv(g, P(conv + ".weight"), b, x, stride, pad, groups, conv);
}

std::string LayerNorm(OnnxGraph& g, const Params& P, const std::string& name, const std::string& x,
                      double eps) {
  return g.Op("LayerNormalization",
              {x, g.Weight(P(name + ".weight"), name + ".weight"),
               g.Weight(P(name + ".bias"), name + ".bias")},
              {A::Int("axis", -1), A::Float("epsilon", static_cast<float>(eps))}, name);
}

// Exact GELU in its Erf form: x * 0.5 * (1 + erf(x / sqrt(2))) (opset 17 has no Gelu).
std::string Gelu(OnnxGraph& g, const std::string& x) {
  std::string e = g.Op("Erf", {g.Op("Mul", {x, g.Scalar(M_SQRT1_2)})});
  return g.Op("Mul", {g.Op("Mul", {x, g.Scalar(0.5)}), g.Op("Add", {e, g.Scalar(1.0)})}, {},
              "gelu");
}

// F::normalize(x, p = 2, dim = axis): x / max(||x||, 1e-12).
std::string L2Normalize(OnnxGraph& g, const std::string& x, int64_t axis) {
  std::string n = g.Op("ReduceL2", {x}, {A::Ints("axes", {axis}), A::Int("keepdims", 1)});
  return g.Op("Div", {x, g.Op("Max", {n, g.Scalar(1e-12)})}, {}, "l2normalize");
}

std::string Resize(OnnxGraph& g, const std::string& x, const std::vector<int64_t>& sizes,
                   bool cubic) {
  std::vector<A> attrs = {A::String("mode", cubic ? "cubic" : "linear"),
                          A::String("coordinate_transformation_mode", "half_pixel")};
  if (cubic) {
    attrs.push_back(A::Float("cubic_coeff_a", -0.75f));  // PyTorch's bicubic
    attrs.push_back(A::Int("exclude_outside", 0));
  }
  return g.Op("Resize", {x, "", "", g.Ints(sizes)}, attrs,
              cubic ? "resize_cubic" : "resize_linear");
}

// ---------------------------------------------------------------------------------------------
// DINOv2

std::string EmitAttention(OnnxGraph& g, const Params& P, const std::string& pre,
                          const std::string& x, int64_t b, int64_t n, int64_t d, int64_t heads) {
  const int64_t hd = d / heads;
  const double scale = std::pow(static_cast<double>(d / heads), -0.5);
  std::string qkv = LinearP(g, P, pre + "qkv", x);
  qkv = Transpose(g, Reshape(g, qkv, {b, n, 3, heads, hd}), {2, 0, 3, 1, 4});
  const std::string q = g.Op("Gather", {qkv, g.IntScalar(0)}, {A::Int("axis", 0)}, "q");
  const std::string k = g.Op("Gather", {qkv, g.IntScalar(1)}, {A::Int("axis", 0)}, "k");
  const std::string v = g.Op("Gather", {qkv, g.IntScalar(2)}, {A::Int("axis", 0)}, "v");
  std::string attn =
      g.Op("MatMul", {g.Op("Mul", {q, g.Scalar(scale)}), Transpose(g, k, {0, 1, 3, 2})});
  attn = g.Op("Softmax", {attn}, {A::Int("axis", -1)}, "attn_softmax");
  std::string out = Transpose(g, g.Op("MatMul", {attn, v}), {0, 2, 1, 3});
  return LinearP(g, P, pre + "proj", Reshape(g, out, {b, n, d}));
}

std::string EmitBlock(OnnxGraph& g, const Params& P, const std::string& pre,
                      const nets::DinoV2Config& c, const std::string& x, int64_t b, int64_t n) {
  std::string y =
      EmitAttention(g, P, pre + "attn.", LayerNorm(g, P, pre + "norm1", x, c.layer_norm_eps), b, n,
                    c.embed_dim, c.num_heads);
  if (P.Has(pre + "ls1.gamma"))
    y = g.Op("Mul", {y, g.Weight(P(pre + "ls1.gamma"), pre + "ls1.gamma")});
  const std::string h = g.Op("Add", {x, y});
  const std::string n2 = LayerNorm(g, P, pre + "norm2", h, c.layer_norm_eps);
  if (c.ffn_layer == "mlp") {
    y = LinearP(g, P, pre + "mlp.fc2", Gelu(g, LinearP(g, P, pre + "mlp.fc1", n2)));
  } else {
    const int64_t hidden = c.FfnHiddenDim();
    auto parts = g.OpN("Split", {LinearP(g, P, pre + "mlp.w12", n2), g.Ints({hidden, hidden})}, 2,
                       {A::Int("axis", -1)});
    const std::string silu = g.Op("Mul", {parts[0], g.Op("Sigmoid", {parts[0]})});
    y = LinearP(g, P, pre + "mlp.w3", g.Op("Mul", {silu, parts[1]}));
  }
  if (P.Has(pre + "ls2.gamma"))
    y = g.Op("Mul", {y, g.Weight(P(pre + "ls2.gamma"), pre + "ls2.gamma")});
  return g.Op("Add", {h, y}, {}, pre + "out");
}

// ---------------------------------------------------------------------------------------------
// DeDoDe decoders

std::string EmitRefiner(OnnxGraph& g, const Params& P, const std::string& pre,
                        const nets::ConvRefinerOptions& o, const std::string& x) {
  std::string x0 = g.Op("Relu", {FoldedConv(g, P, pre + "block1.0", pre + "block1.1", x, 1, 0, 1)});
  x0 = PlainConv(g, P, pre + "block1.3", x0, 1, 0, 1);
  std::string y = x0;
  for (int64_t k = 0; k < o.hidden_blocks; ++k) {
    const std::string b = pre + "hidden_blocks." + std::to_string(k) + ".";
    y = g.Op("Relu", {FoldedConv(g, P, b + "0", b + "1", y, 1, o.kernel_size / 2,
                                 o.dw ? o.hidden_dim : 1)});
    y = PlainConv(g, P, b + "3", y, 1, 0, 1);
  }
  if (o.residual) y = g.Op("Div", {g.Op("Add", {y, x0}), g.Scalar(1.4)});
  return PlainConv(g, P, pre + "out_conv", y, 1, 0, 1);
}

// The coarse-to-fine loop shared by the detector and the descriptor decoders: deltas accumulate
// in float32 and are resized (bicubic for the detector's logits, bilinear for descriptors) with
// the context (bilinear) to the next map's size.
std::string EmitDecoder(OnnxGraph& g, const Params& P,
                        const std::vector<nets::DecoderStage>& stages, int64_t num_prototypes,
                        const std::vector<OnnxMap>& feats, int64_t b, bool cubic_deltas) {
  const size_t n = feats.size();
  RIM_CHECK(n == stages.size()) << "ONNX export: " << n << " feature maps for " << stages.size()
                                << " decoder scales";
  const OnnxType ft = g.float_type();
  std::string acc, ctx;
  for (size_t idx = 0; idx < n; ++idx) {
    const OnnxMap& f = feats[n - 1 - idx];
    const nets::DecoderStage& s = stages[idx];
    const std::string x =
        ctx.empty() ? f.value : g.Op("Concat", {f.value, ctx}, {A::Int("axis", 1)});
    const std::string out = EmitRefiner(g, P, "decoder.layers." + s.scale + ".", s.refiner, x);
    std::string delta = g.Cast(Slice(g, out, 1, 0, num_prototypes), ft, OnnxType::kFloat);
    acc = acc.empty() ? delta : g.Op("Add", {acc, delta}, {}, "decoder_sum");
    if (idx + 1 < n) {
      const OnnxMap& next = feats[n - 2 - idx];
      const int64_t ctx_channels = s.refiner.out_dim - num_prototypes;
      {
        FloatTypeScope fp32(g, OnnxType::kFloat);
        acc = Resize(g, acc, {b, num_prototypes, next.height, next.width}, cubic_deltas);
      }
      ctx = Resize(g, Slice(g, out, 1, num_prototypes, s.refiner.out_dim),
                   {b, ctx_channels, next.height, next.width}, false);
    }
  }
  return acc;
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// Public emitters

std::string EmitDinoV2(OnnxGraph& g, nets::DinoVisionTransformer& vit, const std::string& image,
                       int64_t batch, int64_t height, int64_t width, bool final_norm) {
  torch::NoGradGuard no_grad;
  const nets::DinoV2Config& c = vit->config();
  const int64_t p = c.patch_size, d = c.embed_dim, r = c.num_register_tokens;
  RIM_CHECK(height % p == 0 && width % p == 0)
      << "ONNX export: DINOv2 input " << height << "x" << width << " is not a multiple of the " << p
      << "-pixel patch";
  const int64_t n = (height / p) * (width / p), t = 1 + r + n;
  Params P(*vit, "DINOv2 ViT");
  std::string x = PlainConv(g, P, "patch_embed.proj", image, p, 0, 1);
  x = Transpose(g, Reshape(g, x, {batch, d, n}), {0, 2, 1});
  x = g.Op("Concat", {g.Weight(P("cls_token").expand({batch, 1, d}).contiguous(), "cls_token"), x},
           {A::Int("axis", 1)});
  // The official bicubic interpolation, computed once for the fixed export size.
  const at::Tensor pos = vit->InterpolatePosEncoding(1 + n, height, width);
  x = g.Op("Add", {x, g.Weight(pos, "pos_embed")}, {}, "tokens_with_pos");
  if (r > 0) {
    x = g.Op("Concat",
             {Slice(g, x, 1, 0, 1),
              g.Weight(P("register_tokens").expand({batch, r, d}).contiguous(), "register_tokens"),
              Slice(g, x, 1, 1, kEnd)},
             {A::Int("axis", 1)});
  }
  for (int i = 0; i < c.depth; ++i) {
    x = EmitBlock(g, P, "blocks." + std::to_string(i) + ".", c, x, batch, t);
  }
  if (final_norm) x = LayerNorm(g, P, "norm", x, c.layer_norm_eps);
  return x;
}

OnnxBackboneValues EmitBackbone(OnnxGraph& g, nets::DinoV2Backbone& backbone,
                                const std::string& image, int64_t batch, int64_t height,
                                int64_t width) {
  nets::DinoVisionTransformer vit = backbone->model();
  const nets::DinoV2Config& c = vit->config();
  const int64_t p = c.patch_size, d = c.embed_dim, r = c.num_register_tokens;
  OnnxBackboneValues v;
  v.tokens = EmitDinoV2(g, vit, image, batch, height, width, backbone->config().norm_layer);
  v.token = g.Op("Gather", {v.tokens, g.IntScalar(0)}, {A::Int("axis", 1)}, "cls");
  v.patches = Slice(g, v.tokens, 1, 1 + r, kEnd);
  v.features = Reshape(g, Transpose(g, v.patches, {0, 2, 1}), {batch, d, height / p, width / p});
  return v;
}

std::string EmitSalad(OnnxGraph& g, nets::Salad& salad, const std::string& patches,
                      const std::string& token, int64_t batch, int64_t num_patches) {
  torch::NoGradGuard no_grad;
  const nets::SaladConfig& c = salad->config();
  const int64_t m = c.num_clusters, n = num_patches;
  RIM_CHECK(n > m) << "ONNX export: SALAD needs more local features than clusters (" << n
                   << " patches <= " << m << " clusters); export a larger size";
  Params P(*salad, "SALAD aggregator");
  const OnnxType ft = g.float_type();
  // The token-wise MLPs (1x1 convolutions as MatMuls) in the graph's float type.
  std::string f =
      LinearP(g, P, "cluster_features.3",
              g.Op("Relu", {LinearP(g, P, "cluster_features.0", patches)}));  // (B, N, l)
  std::string s =
      LinearP(g, P, "score.3", g.Op("Relu", {LinearP(g, P, "score.0", patches)}));  // (B, N, m)
  std::string t = LinearP(g, P, "token_features.2",
                          g.Op("Relu", {LinearP(g, P, "token_features.0", token)}));  // (B, g)
  // Optimal transport, aggregation and normalisation in float32.
  FloatTypeScope fp32(g, OnnxType::kFloat);
  f = g.Cast(f, ft, OnnxType::kFloat);
  s = g.Cast(s, ft, OnnxType::kFloat);
  t = g.Cast(t, ft, OnnxType::kFloat);
  const std::string dust =
      g.Weight(P("dust_bin").reshape({1, 1, 1}).expand({batch, 1, n}).contiguous(), "dust_bin");
  const std::string S =
      g.Op("Concat", {Transpose(g, s, {0, 2, 1}), dust}, {A::Int("axis", 1)}, "sinkhorn_s");
  // The marginals exactly as SinkhornLogMatchingProbs computes them (float32).
  const at::Tensor norm = -torch::tensor(std::log(static_cast<double>(n + m)), torch::kFloat);
  at::Tensor log_a = norm.expand({m + 1}).contiguous();
  log_a[m] = log_a[m] + std::log(static_cast<double>(n - m));
  const at::Tensor log_b = norm.expand({n}).contiguous();
  const std::string la = g.Weight(log_a.view({1, m + 1, 1}), "sinkhorn_log_a");
  const std::string lb = g.Weight(log_b.view({1, 1, n}), "sinkhorn_log_b");
  std::string u, v;  // (B, m + 1, 1), (B, 1, n); zero before the first iteration
  for (int i = 0; i < c.sinkhorn_iters; ++i) {
    const std::string sv = v.empty() ? S : g.Op("Add", {S, v});
    u = g.Op("Sub",
             {la, g.Op("ReduceLogSumExp", {sv}, {A::Ints("axes", {2}), A::Int("keepdims", 1)})}, {},
             "sinkhorn_u");
    v = g.Op("Sub",
             {lb, g.Op("ReduceLogSumExp", {g.Op("Add", {S, u})},
                       {A::Ints("axes", {1}), A::Int("keepdims", 1)})},
             {}, "sinkhorn_v");
  }
  std::string log_p = S;
  if (!u.empty()) log_p = g.Op("Add", {g.Op("Add", {S, u}), v});
  log_p = g.Op("Sub", {log_p, g.Weight(norm.reshape({}), "sinkhorn_norm")}, {}, "sinkhorn_log_p");
  const std::string p = g.Op("Exp", {Slice(g, log_p, 1, 0, m)});  // (B, m, N), dust bin dropped
  std::string local = g.Op("MatMul", {Transpose(g, f, {0, 2, 1}), Transpose(g, p, {0, 2, 1})}, {},
                           "salad_aggregate");  // (B, l, m)
  local = Reshape(g, L2Normalize(g, local, 1), {batch, c.cluster_dim * m});
  const std::string desc =
      g.Op("Concat", {L2Normalize(g, t, -1), local}, {A::Int("axis", -1)}, "salad_concat");
  return L2Normalize(g, desc, -1);
}

std::vector<OnnxMap> EmitVgg(OnnxGraph& g, nets::VggFeatures& vgg, const std::string& image,
                             int64_t height, int64_t width) {
  torch::NoGradGuard no_grad;
  const nets::VggOptions& o = vgg->options();
  Params P(*vgg, "VGG stream");
  const std::string pre = o.container + ".";
  std::vector<OnnxMap> maps;
  std::string x = image;
  int64_t channels = 3, h = height, w = width;
  int index = 0, pools = 0;
  for (int c : nets::VggConfig(o.depth)) {
    if (c < 0) {
      maps.push_back({x, channels, h, w});
      if (++pools == o.num_pools) break;  // the last pool's output is not used
      x = g.Op("MaxPool", {x}, {A::Ints("kernel_shape", {2, 2}), A::Ints("strides", {2, 2})});
      h /= 2;
      w /= 2;
      ++index;
      continue;
    }
    const std::string conv = pre + std::to_string(index);
    if (o.batch_norm) {
      x = FoldedConv(g, P, conv, pre + std::to_string(index + 1), x, 1, 1, 1);
      ++index;
    } else {
      x = PlainConv(g, P, conv, x, 1, 1, 1);
    }
    x = g.Op("Relu", {x});
    index += 2;
    channels = c;
  }
  return maps;
}

std::string EmitStudent(OnnxGraph& g, nets::RimStudent& student, const std::string& image,
                        const std::string& token_map, int64_t batch, int64_t height,
                        int64_t width) {
  torch::NoGradGuard no_grad;
  const nets::RimStudentOptions& o = student->options();
  Params P(*student, "RIM student");
  nets::VggFeatures vgg = student->vgg();
  std::vector<OnnxMap> feats = EmitVgg(g, vgg, image, height, width);
  OnnxMap top{token_map, o.token_dim, height / 14, width / 14};
  if (o.bridge == nets::StudentBridge::kMlpAdapter) {
    std::string t = Transpose(g, token_map, {0, 2, 3, 1});
    t = LinearP(g, P, "adapter.2", Gelu(g, LinearP(g, P, "adapter.0", t)));
    top.value = Transpose(g, t, {0, 3, 1, 2});
    top.channels = o.adapter_dim;
  } else if (o.bridge == nets::StudentBridge::kConvAdapter) {
    top.value = PlainConv(g, P, "adapter.0", token_map, 1, 0, 1);
    top.channels = o.adapter_dim;
  }
  feats.push_back(top);
  return EmitDecoder(g, P, o.stages, o.descriptor_dim, feats, batch, /*cubic_deltas=*/false);
}

std::string EmitDetectorLogits(OnnxGraph& g, nets::DedodeDetector& detector,
                               const std::string& image, int64_t batch, int64_t height,
                               int64_t width) {
  torch::NoGradGuard no_grad;
  Params P(*detector, "DeDoDe detector");
  nets::VggFeatures vgg = detector->encoder();
  std::vector<OnnxMap> feats = EmitVgg(g, vgg, image, height, width);
  return EmitDecoder(g, P, detector->options().stages, 1, feats, batch, /*cubic_deltas=*/true);
}

std::string EmitDedodeDescriptor(OnnxGraph& g, nets::DedodeDescriptor& descriptor,
                                 const std::string& image, const std::string& token_map,
                                 int64_t batch, int64_t height, int64_t width) {
  torch::NoGradGuard no_grad;
  const nets::DedodeDescriptorOptions& o = descriptor->options();
  RIM_CHECK(o.with_dinov2 == !token_map.empty())
      << (o.with_dinov2 ? "ONNX export: DeDoDe-G decodes its DINOv2's token map; emit the attached "
                          "ViT (EmitDinoV2) and pass its (B, C, H/14, W/14) map"
                        : "ONNX export: DeDoDe-B takes no token map");
  Params P(*descriptor, "DeDoDe descriptor");
  nets::VggFeatures vgg = descriptor->vgg();
  std::vector<OnnxMap> feats = EmitVgg(g, vgg, image, height, width);
  if (o.with_dinov2) feats.push_back({token_map, o.dinov2_dim, height / 14, width / 14});
  return EmitDecoder(g, P, o.stages, o.descriptor_dim, feats, batch, /*cubic_deltas=*/false);
}

OnnxDetections EmitTopK(OnnxGraph& g, const std::string& logits, int64_t batch, int64_t height,
                        int64_t width, int64_t num_keypoints, bool remove_borders) {
  torch::NoGradGuard no_grad;
  RIM_CHECK(num_keypoints > 0 && num_keypoints <= height * width)
      << "ONNX export: num_keypoints must lie in 1.." << height * width << ", got "
      << num_keypoints;
  FloatTypeScope fp32(g, OnnxType::kFloat);
  const int64_t hw = height * width;
  // Image-wide softmax (one logit channel), then the coverage re-weighting of
  // SampleKeypointsTopK: separable zero-padded 51-tap Gaussian of (p + 1e-6) * 1e4.
  std::string p =
      g.Op("Softmax", {Reshape(g, logits, {batch, hw})}, {A::Int("axis", -1)}, "keypoint_p");
  p = Reshape(g, p, {batch, 1, height, width});
  const at::Tensor taps = (-torch::linspace(-2, 2, 51, torch::kFloat).pow(2)).exp();
  std::string dens = g.Op("Mul", {g.Op("Add", {p, g.Scalar(1e-6)}), g.Scalar(10000)});
  dens = g.Op("Conv", {dens, g.Weight(taps.view({1, 1, 1, 51}), "coverage_x")},
              {A::Ints("kernel_shape", {1, 51}), A::Ints("pads", {0, 25, 0, 25})}, "density_x");
  dens = g.Op("Conv", {dens, g.Weight(taps.view({1, 1, 51, 1}), "coverage_y")},
              {A::Ints("kernel_shape", {51, 1}), A::Ints("pads", {25, 0, 25, 0})}, "density");
  // (density + 1e-8)^-1/2 as 1 / sqrt (what torch's pow(-0.5) computes).
  const std::string inv = g.Op("Reciprocal", {g.Op("Sqrt", {g.Op("Add", {dens, g.Scalar(1e-8)})})});
  std::string score = g.Op("Mul", {p, inv}, {}, "scoremap");
  if (remove_borders) {
    at::Tensor frame = torch::zeros({1, 1, height, width});
    using torch::indexing::Slice;
    frame.index_put_({"...", Slice(4, -4), Slice(4, -4)}, 1);
    score = g.Op("Mul", {score, g.Weight(frame, "border_frame")});
  }
  auto top = g.OpN("TopK", {Reshape(g, score, {batch, hw}), g.Ints({num_keypoints})}, 2,
                   {A::Int("axis", -1), A::Int("largest", 1), A::Int("sorted", 1)}, "topk");
  OnnxDetections d;
  d.scores = top[0];
  d.keypoints = g.Op(
      "Gather",
      {g.Weight(nets::NormalizedPixelGrid(height, width, torch::kFloat), "keypoint_grid"), top[1]},
      {A::Int("axis", 0)}, "keypoints");
  return d;
}

std::string EmitSampleDescriptors(OnnxGraph& g, const std::string& dense,
                                  const std::string& keypoints) {
  const std::string grid = g.Op("Unsqueeze", {keypoints, g.Ints({1})});  // (B, 1, N, 2)
  std::string s = g.Op("GridSample", {dense, grid},
                       {A::String("mode", "bilinear"), A::String("padding_mode", "zeros"),
                        A::Int("align_corners", 0)},
                       "sample_descriptors");  // (B, C, 1, N)
  return Transpose(g, g.Op("Squeeze", {s, g.Ints({2})}), {0, 2, 1});
}

// ---------------------------------------------------------------------------------------------
// The whole model

nlohmann::json OnnxMetadata(const ExportInfo& info, const OnnxExportOptions& onnx_options) {
  nlohmann::json j = info.ToJson();
  j["graph"] = "onnx";
  j["opset"] = OnnxGraph::kOpset;
  j["precision"] = onnx_options.half ? "float16" : "float32";
  j["input"]["name"] = "images";
  return j;
}

ExportInfo ExportRimModelOnnx(nets::RimModel& model, const ExportOptions& options,
                              const OnnxExportOptions& onnx_options, const std::string& path) {
  options.Check();
  model->eval();
  torch::NoGradGuard no_grad;
  const int64_t b = options.batch, h = options.height, w = options.width;
  const bool keypoints = options.num_keypoints > 0;
  const bool describe = options.describe && keypoints;

  ExportInfo info;
  info.rim_version = RIM_VERSION_STR;
  info.torch_version = TORCH_VERSION;
  info.height = options.height;
  info.width = options.width;
  info.batch = options.batch;
  info.num_keypoints = options.num_keypoints;
  std::copy(std::begin(kImageNetMean), std::end(kImageNetMean), info.mean.begin());
  std::copy(std::begin(kImageNetStd), std::end(kImageNetStd), info.std.begin());
  info.outputs = {"global"};
  if (options.dense) info.outputs.push_back("dense");
  if (keypoints) {
    info.outputs.push_back("keypoints");
    info.outputs.push_back("scores");
    if (describe) info.outputs.push_back("descriptors");
  }
  info.model_config = model->config().ToJson();
  info.weights_fingerprint = RimWeightsFingerprint(model);

  OnnxGraph g("rim");
  const std::string images = g.Input("images", {b, 3, h, w}, OnnxType::kFloat);
  const OnnxType ft = onnx_options.half ? OnnxType::kHalf : OnnxType::kFloat;
  g.set_float_type(ft);
  const std::string x = g.Cast(images, OnnxType::kFloat, ft);

  nets::DinoV2Backbone backbone = model->retriever()->backbone();
  nets::Salad salad = model->retriever()->aggregator();
  const int64_t patch = backbone->config().model.patch_size;
  const OnnxBackboneValues tokens = EmitBackbone(g, backbone, x, b, h, w);
  const std::string global =
      EmitSalad(g, salad, tokens.patches, tokens.token, b, (h / patch) * (w / patch));
  g.Output(global, "global", {b, salad->config().DescriptorDim()}, OnnxType::kFloat);

  nets::RimStudent student = model->student();
  const int64_t c = student->options().descriptor_dim;
  std::string dense;
  if (options.dense || describe) {
    dense = EmitStudent(g, student, x, tokens.features, b, h, w);
    if (options.dense) g.Output(dense, "dense", {b, c, h, w}, OnnxType::kFloat);
  }
  if (keypoints) {
    nets::DedodeDetector detector = model->detector();
    const std::string logits = EmitDetectorLogits(g, detector, x, b, h, w);
    const OnnxDetections d =
        EmitTopK(g, logits, b, h, w, options.num_keypoints, detector->options().remove_borders);
    g.Output(d.keypoints, "keypoints", {b, options.num_keypoints, 2}, OnnxType::kFloat);
    g.Output(d.scores, "scores", {b, options.num_keypoints}, OnnxType::kFloat);
    if (describe) {
      g.Output(EmitSampleDescriptors(g, dense, d.keypoints), "descriptors",
               {b, options.num_keypoints, c}, OnnxType::kFloat);
    }
  }
  const nlohmann::json meta = OnnxMetadata(info, onnx_options);
  std::map<std::string, std::string> props = {{"rim.json", meta.dump(1)}};
  if (!options.calibration_json.empty()) props["rim.calibration.json"] = options.calibration_json;
  g.Save(path, props, RIM_VERSION_STR,
         "RIM inference graph: images (B, 3, H, W) ImageNet-normalised RGB -> global, dense, "
         "keypoints, scores, descriptors (see metadata rim.json)");
  return info;
}

}  // namespace rim::deploy
