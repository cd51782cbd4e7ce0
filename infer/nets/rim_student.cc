#include "infer/nets/rim_student.h"

#include <ATen/record_function.h>

#include <torch/torch.h>

#include "data/core/check.h"

namespace rim::nets {

StudentBridge ParseStudentBridge(const std::string& name) {
  if (name == "native768" || name == "native") return StudentBridge::kNative768;
  if (name == "mlp") return StudentBridge::kMlpAdapter;
  if (name == "conv") return StudentBridge::kConvAdapter;
  RIM_FAIL() << "unknown student bridge '" << name << "' (expected native768, mlp or conv)";
}

std::string StudentBridgeName(StudentBridge bridge) {
  switch (bridge) {
    case StudentBridge::kNative768:
      return "native768";
    case StudentBridge::kMlpAdapter:
      return "mlp";
    case StudentBridge::kConvAdapter:
      return "conv";
  }
  return "?";
}

std::vector<DecoderStage> RimStudentNativeStages(int64_t token_dim, int64_t top_hidden) {
  std::vector<DecoderStage> stages = DedodeDescriptorGStages(token_dim);
  stages.front().refiner.hidden_dim = top_hidden;
  return stages;
}

void RimStudentOptions::Check() const {
  RIM_CHECK(token_dim > 0 && adapter_dim > 0 && adapter_hidden > 0 && descriptor_dim > 0)
      << "RIM student widths must be positive";
  RIM_CHECK(stages.empty() || (stages.size() == 5 && stages.front().scale == "14"))
      << "RIM student decoder needs 5 stages starting with \"14\", got " << stages.size();
}

RimStudentImpl::RimStudentImpl(const RimStudentOptions& options) : options_(options) {
  options_.Check();
  const bool native = options_.bridge == StudentBridge::kNative768;
  if (options_.stages.empty()) {
    options_.stages = native ? RimStudentNativeStages(options_.token_dim)
                             : DedodeDescriptorGStages(options_.adapter_dim);
  }
  const int64_t top_in = options_.stages.front().refiner.in_dim;
  RIM_CHECK(top_in == (native ? options_.token_dim : options_.adapter_dim))
      << "RIM student: the \"14\" stage takes " << top_in << " channels but the "
      << StudentBridgeName(options_.bridge) << " bridge gives "
      << (native ? options_.token_dim : options_.adapter_dim);
  encoder_ = register_module("encoder", VggDinov2Encoder(options_.vgg_depth));
  if (options_.bridge == StudentBridge::kMlpAdapter) {
    adapter_ = torch::nn::Sequential(
        torch::nn::Linear(options_.token_dim, options_.adapter_hidden), torch::nn::GELU(),
        torch::nn::Linear(options_.adapter_hidden, options_.adapter_dim));
  } else if (options_.bridge == StudentBridge::kConvAdapter) {
    adapter_ = torch::nn::Sequential(
        torch::nn::Conv2d(torch::nn::Conv2dOptions(options_.token_dim, options_.adapter_dim, 1)));
  }
  if (adapter_) register_module("adapter", adapter_);
  decoder_ = register_module("decoder", Decoder(options_.stages, options_.descriptor_dim));
}

at::Tensor RimStudentImpl::TokenMap(const at::Tensor& tokens, int64_t height, int64_t width) {
  if (tokens.dim() == 4) return tokens;
  RIM_CHECK_EQ(tokens.dim(), 3) << "tokens must be (B, N, C) or (B, C, h, w), got "
                                << tokens.sizes();
  const int64_t h = height / 14, w = width / 14;
  RIM_CHECK(tokens.size(1) == h * w) << "tokens: " << tokens.size(1) << " patches for a " << height
                                     << "x" << width << " image (expected " << h * w << ")";
  return tokens.permute({0, 2, 1}).reshape({tokens.size(0), tokens.size(2), h, w});
}

at::Tensor RimStudentImpl::Decode(const std::vector<at::Tensor>& vgg_features,
                                  const at::Tensor& token_map) {
  RECORD_USER_SCOPE("rim::decoder");
  RIM_CHECK(token_map.dim() == 4 && token_map.size(1) == options_.token_dim)
      << "RIM student expects a (B, " << options_.token_dim << ", h, w) token map, got "
      << token_map.sizes();
  at::Tensor top = token_map;
  if (options_.bridge == StudentBridge::kMlpAdapter) {
    top = adapter_->forward(top.permute({0, 2, 3, 1})).permute({0, 3, 1, 2}).contiguous();
  } else if (options_.bridge == StudentBridge::kConvAdapter) {
    top = adapter_->forward(top);
  }
  std::vector<at::Tensor> feats = vgg_features;
  feats.push_back(top);
  const auto& scales = decoder_->scales();
  RIM_CHECK_EQ(feats.size(), scales.size())
      << "RIM student: " << feats.size() << " maps for " << scales.size() << " scales";
  namespace F = torch::nn::functional;
  at::Tensor descriptor, context;
  const int64_t n = static_cast<int64_t>(scales.size());
  for (int64_t idx = 0; idx < n; ++idx) {
    auto [delta, ctx] = decoder_->forward(feats[n - 1 - idx], context, scales[idx]);
    descriptor = descriptor.defined() ? descriptor + delta : delta;
    context = ctx;
    if (idx < n - 1) {
      auto opts =
          F::InterpolateFuncOptions()
              .size(std::vector<int64_t>{feats[n - 2 - idx].size(-2), feats[n - 2 - idx].size(-1)})
              .mode(torch::kBilinear)
              .align_corners(false);
      descriptor = F::interpolate(descriptor, opts);
      context = F::interpolate(context, opts);
    }
  }
  return descriptor;
}

at::Tensor RimStudentImpl::forward(const at::Tensor& image, const at::Tensor& tokens) {
  RIM_CHECK(image.dim() == 4 && image.size(2) % 14 == 0 && image.size(3) % 14 == 0)
      << "RIM student needs (B, 3, H, W) with H, W multiples of 14, got " << image.sizes();
  return Decode(encoder_->vgg->forward(image), TokenMap(tokens, image.size(2), image.size(3)));
}

int64_t CountParameters(const torch::nn::Module& module) {
  int64_t n = 0;
  for (const auto& p : module.parameters()) n += p.numel();
  return n;
}

int64_t RimStudentImpl::DecoderParameters() const { return CountParameters(*decoder_); }

int64_t RimStudentImpl::AdapterParameters() const {
  return adapter_ ? CountParameters(*adapter_) : 0;
}

}  // namespace rim::nets
