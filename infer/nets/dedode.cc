#include "infer/nets/dedode.h"

#include <ATen/record_function.h>

#include <torch/torch.h>

#include <algorithm>

#include "data/core/check.h"

namespace rim::nets {
namespace {

namespace F = torch::nn::functional;

torch::nn::Sequential MakeBlock(int64_t in_dim, int64_t out_dim, bool dw, int64_t kernel_size) {
  if (dw) {
    RIM_CHECK(out_dim % in_dim == 0) << "ConvRefiner: depthwise block needs out_dim (" << out_dim
                                     << ") divisible by in_dim (" << in_dim << ")";
  }
  return torch::nn::Sequential(
      torch::nn::Conv2d(torch::nn::Conv2dOptions(in_dim, out_dim, kernel_size)
                            .stride(1)
                            .padding(kernel_size / 2)
                            .groups(dw ? in_dim : 1)
                            .bias(true)),
      torch::nn::BatchNorm2d(out_dim), torch::nn::ReLU(torch::nn::ReLUOptions(true)),
      torch::nn::Conv2d(torch::nn::Conv2dOptions(out_dim, out_dim, 1)));
}

std::vector<int64_t> SpatialSize(const at::Tensor& x) { return {x.size(-2), x.size(-1)}; }

}  // namespace

DecoderStage MakeDecoderStage(const std::string& scale, int64_t in, int64_t hidden, int64_t out,
                              int64_t hidden_blocks) {
  DecoderStage s;
  s.scale = scale;
  s.refiner.in_dim = in;
  s.refiner.hidden_dim = hidden;
  s.refiner.out_dim = out;
  s.refiner.hidden_blocks = hidden_blocks;
  s.refiner.residual = true;
  return s;
}

void ConvRefinerOptions::Check() const {
  RIM_CHECK(in_dim > 0 && hidden_dim > 0 && out_dim > 0)
      << "ConvRefiner dims must be positive, got " << in_dim << ", " << hidden_dim << ", "
      << out_dim;
  RIM_CHECK(kernel_size > 0 && kernel_size % 2 == 1)
      << "ConvRefiner kernel_size must be odd, got " << kernel_size;
  RIM_CHECK_GE(hidden_blocks, 0) << "ConvRefiner hidden_blocks must be >= 0";
}

ConvRefinerImpl::ConvRefinerImpl(const ConvRefinerOptions& options) : options_(options) {
  options_.Check();
  block1 = register_module("block1", MakeBlock(options_.in_dim, options_.hidden_dim, false, 1));
  hidden_blocks = torch::nn::ModuleList();
  for (int64_t k = 0; k < options_.hidden_blocks; ++k) {
    blocks_.push_back(
        MakeBlock(options_.hidden_dim, options_.hidden_dim, options_.dw, options_.kernel_size));
    hidden_blocks->push_back(blocks_.back());
  }
  register_module("hidden_blocks", hidden_blocks);
  out_conv = register_module("out_conv", torch::nn::Conv2d(torch::nn::Conv2dOptions(
                                             options_.hidden_dim, options_.out_dim, 1)));
}

namespace {

// A MakeBlock in inference: its BatchNorm (eval statistics) folded into the first convolution.
// Folded on every pass (the weights are small next to the activations), so loading, moving or
// training the module never leaves a stale copy; a trace records the fold and freezing makes it a
// constant.
at::Tensor FoldedBlock(torch::nn::Sequential& block, const at::Tensor& x, int64_t groups) {
  const auto& conv = *block[0]->as<torch::nn::Conv2dImpl>();
  const auto [weight, bias] =
      FoldedConvBatchNorm(conv, *block[1]->as<torch::nn::BatchNorm2dImpl>());
  const int64_t k = conv.weight.size(-1);
  at::Tensor y = torch::conv2d(x, weight, bias, /*stride=*/{1, 1}, /*padding=*/{k / 2, k / 2},
                               /*dilation=*/{1, 1}, groups);
  return block[3]->as<torch::nn::Conv2dImpl>()->forward(torch::relu_(y));
}

}  // namespace

at::Tensor ConvRefinerImpl::forward(const at::Tensor& feats) {
  RIM_CHECK(feats.dim() == 4 && feats.size(1) == options_.in_dim)
      << "ConvRefiner expects (B, " << options_.in_dim << ", H, W), got " << feats.sizes();
  // In the inference layout, channels-last: the depthwise and 1x1 convolutions of these
  // small-channel maps spent more time in layout reorders than in arithmetic (docs/benchmarks.md).
  const bool inference = InInferenceLayout(*this, inference_layout_);
  const auto run = [inference](torch::nn::Sequential& block, const at::Tensor& in, int64_t groups) {
    return inference ? FoldedBlock(block, in, groups) : block->forward(in);
  };
  const at::Tensor x0 =
      run(block1, inference ? feats.contiguous(at::MemoryFormat::ChannelsLast) : feats, 1);
  at::Tensor x = x0;
  for (auto& block : blocks_) x = run(block, x, options_.dw ? options_.hidden_dim : 1);
  if (options_.residual) x = (x + x0) / 1.4;
  return out_conv->forward(x);
}

void UseInferenceLayout(torch::nn::Module& module, bool on) {
  for (const auto& m : module.modules(/*include_self=*/true)) {
    if (auto* vgg = dynamic_cast<VggFeaturesImpl*>(m.get())) vgg->set_inference_layout(on);
    if (auto* refiner = dynamic_cast<ConvRefinerImpl*>(m.get())) refiner->set_inference_layout(on);
  }
}

DecoderImpl::DecoderImpl(const std::vector<DecoderStage>& stages, int64_t num_prototypes)
    : num_prototypes_(num_prototypes) {
  RIM_CHECK(!stages.empty()) << "DeDoDe decoder needs at least one scale";
  RIM_CHECK_GT(num_prototypes, 0) << "num_prototypes must be positive";
  std::vector<std::pair<std::string, std::shared_ptr<torch::nn::Module>>> refiners;
  for (const auto& s : stages) {
    RIM_CHECK(std::find(scales_.begin(), scales_.end(), s.scale) == scales_.end())
        << "DeDoDe decoder: scale '" << s.scale << "' twice";
    RIM_CHECK_GE(s.refiner.out_dim, num_prototypes)
        << "DeDoDe decoder scale " << s.scale << ": out_dim " << s.refiner.out_dim
        << " < num_prototypes " << num_prototypes;
    refiners.emplace_back(s.scale, ConvRefiner(s.refiner).ptr());
    scales_.push_back(s.scale);
  }
  layers = torch::nn::ModuleDict(refiners);
  register_module("layers", layers);
}

std::pair<at::Tensor, at::Tensor> DecoderImpl::forward(const at::Tensor& features,
                                                       const at::Tensor& context,
                                                       const std::string& scale) {
  RIM_CHECK(layers->contains(scale)) << "DeDoDe decoder has no scale '" << scale << "'";
  at::Tensor x = context.defined() ? torch::cat({features, context}, 1) : features;
  at::Tensor out = layers[scale]->as<ConvRefinerImpl>()->forward(x);
  using torch::indexing::Slice;
  return {out.index({Slice(), Slice(0, num_prototypes_)}),
          out.index({Slice(), Slice(num_prototypes_, torch::indexing::None)})};
}

// ---------------------------------------------------------------------------------------------

std::vector<DecoderStage> DedodeDetectorLStages() {
  return {MakeDecoderStage("8", 512, 512, 256 + 1, 8),
          MakeDecoderStage("4", 256 + 256, 256, 128 + 1, 8),
          MakeDecoderStage("2", 128 + 128, 128, 64 + 1, 8),
          MakeDecoderStage("1", 64 + 64, 64, 1 + 1, 8)};
}

std::vector<DecoderStage> DedodeDetectorBStages() {
  return {MakeDecoderStage("8", 512, 512, 256 + 1, 5),
          MakeDecoderStage("4", 256 + 256, 256, 128 + 1, 5),
          MakeDecoderStage("2", 128 + 128, 64, 32 + 1, 5),
          MakeDecoderStage("1", 64 + 32, 32, 1 + 1, 5)};
}

std::vector<DecoderStage> DedodeDescriptorBStages() {
  return {MakeDecoderStage("8", 512, 512, 256 + 256, 5),
          MakeDecoderStage("4", 256 + 256, 256, 128 + 256, 5),
          MakeDecoderStage("2", 128 + 128, 64, 32 + 256, 5),
          MakeDecoderStage("1", 64 + 32, 32, 1 + 256, 5)};
}

std::vector<DecoderStage> DedodeDescriptorGStages(int64_t dinov2_dim) {
  return {MakeDecoderStage("14", dinov2_dim, 768, 512 + 256, 5),
          MakeDecoderStage("8", 512 + 512, 512, 256 + 256, 5),
          MakeDecoderStage("4", 256 + 256, 256, 128 + 256, 5),
          MakeDecoderStage("2", 128 + 128, 64, 32 + 256, 5),
          MakeDecoderStage("1", 64 + 32, 32, 1 + 256, 5)};
}

DedodeDescriptorOptions DedodeDescriptorBOptions() {
  DedodeDescriptorOptions o;
  o.stages = DedodeDescriptorBStages();
  return o;
}

DedodeDescriptorOptions DedodeDescriptorGOptions(int64_t dinov2_dim) {
  DedodeDescriptorOptions o;
  o.with_dinov2 = true;
  o.dinov2_dim = dinov2_dim;
  o.stages = DedodeDescriptorGStages(dinov2_dim);
  return o;
}

void DedodeDetectorOptions::Check() const {
  RIM_CHECK(vgg_depth == 11 || vgg_depth == 13 || vgg_depth == 19)
      << "DeDoDe encoder VGG size must be 11, 13 or 19, got " << vgg_depth;
  RIM_CHECK(stages.empty() || stages.size() == 4)
      << "DeDoDe detector decodes 4 scales, got " << stages.size();
}

void DedodeDescriptorOptions::Check() const {
  RIM_CHECK(vgg_depth == 11 || vgg_depth == 13 || vgg_depth == 19)
      << "DeDoDe encoder VGG size must be 11, 13 or 19, got " << vgg_depth;
  RIM_CHECK_GT(descriptor_dim, 0) << "descriptor_dim must be positive";
  const size_t expected = with_dinov2 ? 5 : 4;
  RIM_CHECK(stages.empty() || stages.size() == expected)
      << "DeDoDe descriptor " << (with_dinov2 ? "G" : "B") << " decodes " << expected
      << " scales, got " << stages.size();
}

at::Tensor NormalizedPixelGrid(int64_t height, int64_t width, const at::TensorOptions& options) {
  // As DeDoDe's get_grid: linspace(-1 + 1/n, 1 - 1/n, n) per axis, (x, y) order.
  at::Tensor ys = torch::linspace(-1 + 1.0 / height, 1 - 1.0 / height, height, options);
  at::Tensor xs = torch::linspace(-1 + 1.0 / width, 1 - 1.0 / width, width, options);
  auto mesh = torch::meshgrid({ys, xs}, "ij");
  return torch::stack({mesh[1], mesh[0]}, -1).reshape({height * width, 2});
}

Detections SampleKeypointsTopK(const at::Tensor& keypoint_p, int64_t num_keypoints,
                               bool remove_borders) {
  RIM_CHECK_EQ(keypoint_p.dim(), 3) << "score map must be (B, H, W), got " << keypoint_p.sizes();
  const int64_t b = keypoint_p.size(0), h = keypoint_p.size(1), w = keypoint_p.size(2);
  RIM_CHECK(num_keypoints > 0 && num_keypoints <= h * w)
      << "num_keypoints must lie in 1.." << h * w << ", got " << num_keypoints;
  Detections d;
  d.keypoint_p = keypoint_p;
  at::Tensor weights = (-torch::linspace(-2, 2, 51, keypoint_p.options()).pow(2)).exp();
  weights = weights.view({1, 1, 1, 51});
  // Every size as two values (the profiler counts a convolution's FLOPs only then).
  const std::vector<int64_t> stride = {1, 1}, pad_x = {0, 51 / 2}, pad_y = {51 / 2, 0},
                             dilation = {1, 1};
  at::Tensor density_x = torch::conv2d((keypoint_p.unsqueeze(1) + 1e-6) * 10000, weights,
                                       at::Tensor(), stride, pad_x, dilation);
  at::Tensor density =
      torch::conv2d(density_x, weights.view({1, 1, 51, 1}), at::Tensor(), stride, pad_y, dilation)
          .select(1, 0);
  at::Tensor scoremap = keypoint_p * (density + 1e-8).pow(-0.5);
  if (remove_borders) {
    at::Tensor frame = torch::zeros_like(scoremap);
    using torch::indexing::Slice;
    frame.index_put_({"...", Slice(4, -4), Slice(4, -4)}, 1);
    scoremap = scoremap * frame;
  }
  d.scoremap = scoremap;
  at::Tensor flat = scoremap.reshape({b, h * w});
  d.indices = std::get<1>(torch::topk(flat, num_keypoints, -1, true, true));
  at::Tensor grid = NormalizedPixelGrid(h, w, keypoint_p.options());
  d.keypoints = grid.index({d.indices});  // (B, N, 2)
  d.confidence = flat.gather(1, d.indices);
  return d;
}

DedodeDetectorImpl::DedodeDetectorImpl(const DedodeDetectorOptions& options) : options_(options) {
  options_.Check();
  if (options_.stages.empty()) options_.stages = DedodeDetectorLStages();
  VggOptions vgg;
  vgg.depth = options_.vgg_depth;
  vgg.batch_norm = true;
  vgg.container = "layers";
  encoder_ = register_module("encoder", VggFeatures(vgg));
  decoder_ = register_module("decoder", Decoder(options_.stages, 1));
}

at::Tensor DedodeDetectorImpl::forward(const at::Tensor& image) {
  RECORD_USER_SCOPE("rim::detector");
  std::vector<at::Tensor> feats = encoder_->forward(image);
  const auto& scales = decoder_->scales();
  RIM_CHECK_EQ(feats.size(), scales.size())
      << "encoder gives " << feats.size() << " maps for " << scales.size() << " scales";
  at::Tensor logits, context;
  const int64_t n = static_cast<int64_t>(scales.size());
  for (int64_t idx = 0; idx < n; ++idx) {
    const at::Tensor& f = feats[n - 1 - idx];
    auto [delta, ctx] = decoder_->forward(f, context, scales[idx]);
    logits = logits.defined() ? logits + delta.to(torch::kFloat) : delta.to(torch::kFloat);
    context = ctx;
    if (idx < n - 1) {
      auto size = SpatialSize(feats[n - 2 - idx]);
      logits = F::interpolate(
          logits,
          F::InterpolateFuncOptions().size(size).mode(torch::kBicubic).align_corners(false));
      context = F::interpolate(
          context.to(torch::kFloat),
          F::InterpolateFuncOptions().size(size).mode(torch::kBilinear).align_corners(false));
    }
  }
  return logits;
}

Detections DedodeDetectorImpl::DetectFromLogits(const at::Tensor& logits,
                                                int64_t num_keypoints) const {
  RECORD_USER_SCOPE("rim::top_k");
  RIM_CHECK_EQ(logits.dim(), 4) << "logits must be (B, K, H, W), got " << logits.sizes();
  const int64_t b = logits.size(0), k = logits.size(1), h = logits.size(2), w = logits.size(3);
  at::Tensor p = logits.reshape({b, k * h * w}).softmax(-1).reshape({b, k, h * w}).sum(1);
  return SampleKeypointsTopK(p.reshape({b, h, w}), num_keypoints, options_.remove_borders);
}

Detections DedodeDetectorImpl::Detect(const at::Tensor& image, int64_t num_keypoints) {
  torch::NoGradGuard no_grad;
  return DetectFromLogits(forward(image), num_keypoints);
}

// ---------------------------------------------------------------------------------------------

VggDinov2EncoderImpl::VggDinov2EncoderImpl(int vgg_depth) {
  VggOptions o;
  o.depth = vgg_depth;
  o.container = "layers";
  vgg = register_module("vgg", VggFeatures(o));
}

DedodeDescriptorImpl::DedodeDescriptorImpl(const DedodeDescriptorOptions& options)
    : options_(options) {
  options_.Check();
  if (options_.stages.empty()) {
    options_.stages = options_.with_dinov2 ? DedodeDescriptorGStages(options_.dinov2_dim)
                                           : DedodeDescriptorBStages();
  }
  if (options_.with_dinov2) {
    g_encoder_ = register_module("encoder", VggDinov2Encoder(options_.vgg_depth));
    vgg_ = g_encoder_->vgg;
  } else {
    VggOptions o;
    o.depth = options_.vgg_depth;
    o.container = "layers";
    vgg_ = register_module("encoder", VggFeatures(o));
  }
  decoder_ = register_module("decoder", Decoder(options_.stages, options_.descriptor_dim));
}

void DedodeDescriptorImpl::AttachDinov2(std::shared_ptr<torch::nn::Module> model,
                                        PatchTokenFn patch_tokens) {
  RIM_CHECK(options_.with_dinov2) << "AttachDinov2: descriptor built without a DINOv2 stream";
  RIM_CHECK(static_cast<bool>(patch_tokens)) << "AttachDinov2: empty patch-token function";
  dinov2_ = std::move(model);
  patch_tokens_ = std::move(patch_tokens);
}

at::Tensor DedodeDescriptorImpl::PatchTokens(const at::Tensor& image) const {
  RIM_CHECK(has_dinov2()) << "DeDoDe-G: no DINOv2 attached (AttachDinov2)";
  RIM_CHECK(image.size(-2) % 14 == 0 && image.size(-1) % 14 == 0)
      << "DeDoDe-G needs H and W divisible by 14, got " << image.sizes();
  torch::NoGradGuard no_grad;
  return patch_tokens_(image);
}

at::Tensor DedodeDescriptorImpl::Decode(const std::vector<at::Tensor>& vgg_features,
                                        const at::Tensor& tokens) {
  RECORD_USER_SCOPE("rim::decoder");
  std::vector<at::Tensor> feats = vgg_features;
  if (options_.with_dinov2) {
    RIM_CHECK(tokens.defined() && tokens.dim() == 4)
        << "DeDoDe-G decode needs the patch-token map (B, C, h, w)";
    feats.push_back(tokens);
  }
  const auto& scales = decoder_->scales();
  RIM_CHECK_EQ(feats.size(), scales.size())
      << "encoder gives " << feats.size() << " maps for " << scales.size() << " scales";
  at::Tensor descriptor, context;
  const int64_t n = static_cast<int64_t>(scales.size());
  for (int64_t idx = 0; idx < n; ++idx) {
    auto [delta, ctx] = decoder_->forward(feats[n - 1 - idx], context, scales[idx]);
    descriptor = descriptor.defined() ? descriptor + delta : delta;
    context = ctx;
    if (idx < n - 1) {
      auto opts = F::InterpolateFuncOptions()
                      .size(SpatialSize(feats[n - 2 - idx]))
                      .mode(torch::kBilinear)
                      .align_corners(false);
      descriptor = F::interpolate(descriptor, opts);
      context = F::interpolate(context, opts);
    }
  }
  return descriptor.to(torch::kFloat);
}

at::Tensor DedodeDescriptorImpl::forward(const at::Tensor& image) {
  at::Tensor tokens;
  if (options_.with_dinov2) tokens = PatchTokens(image);
  return Decode(vgg_->forward(image), tokens);
}

void AttachDinov2(DedodeDescriptor& descriptor, DinoVisionTransformer vit) {
  RIM_CHECK_EQ(vit->config().embed_dim, descriptor->options().dinov2_dim)
      << "DeDoDe-G expects a DINOv2 of width " << descriptor->options().dinov2_dim << ", got "
      << vit->config().embed_dim;
  RIM_CHECK_EQ(vit->config().patch_size, 14) << "DeDoDe-G expects 14-pixel patches";
  DinoVisionTransformer model = vit;
  descriptor->AttachDinov2(vit.ptr(), [model](const at::Tensor& image) mutable {
    const int64_t b = image.size(0), h = image.size(2) / 14, w = image.size(3) / 14;
    at::Tensor x = image.to(model->cls_token().scalar_type());
    at::Tensor tokens = model->ForwardFeatures(x).x_norm_patchtokens;  // (B, h * w, C)
    return tokens.permute({0, 2, 1}).reshape({b, -1, h, w}).to(torch::kFloat);
  });
}

at::Tensor SampleDescriptors(const at::Tensor& dense, const at::Tensor& keypoints) {
  RECORD_USER_SCOPE("rim::sample_descriptors");
  RIM_CHECK_EQ(dense.dim(), 4) << "dense descriptors must be (B, C, H, W), got " << dense.sizes();
  RIM_CHECK(keypoints.dim() == 3 && keypoints.size(2) == 2 && keypoints.size(0) == dense.size(0))
      << "keypoints must be (B, N, 2) with B = " << dense.size(0) << ", got " << keypoints.sizes();
  at::Tensor sampled = F::grid_sample(dense.to(torch::kFloat), keypoints.unsqueeze(1),
                                      F::GridSampleFuncOptions()
                                          .mode(torch::kBilinear)
                                          .padding_mode(torch::kZeros)
                                          .align_corners(false));
  return sampled.select(2, 0).transpose(1, 2);  // (B, C, 1, N) -> (B, N, C)
}

at::Tensor DedodeDescriptorImpl::Describe(const at::Tensor& image, const at::Tensor& keypoints) {
  torch::NoGradGuard no_grad;
  return SampleDescriptors(forward(image), keypoints);
}

}  // namespace rim::nets
