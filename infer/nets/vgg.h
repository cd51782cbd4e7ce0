// VGG feature streams with torchvision's layer indices (torchvision.models.vgg{11,13,16,19}[_bn]).
//
// The stream is torchvision's `features` Sequential: for each configuration entry a 3x3 conv
// (padding 1), a BatchNorm2d for the -BN variants, and a ReLU; "M" entries are MaxPool2d(2, 2).
// Parameters are named `<container>.<index>.*` with torchvision's indices, so
// `features.0.weight` (torchvision) or `layers.0.weight` (DeDoDe's encoders, which hold
// `vgg19_bn().features[:40]` in a ModuleList called `layers`) load without renaming.
//
// Forward returns the input of every MaxPool2d kept in the stream — the stride-1/2/4/8 maps
// (64/128/256/512 channels) that DeDoDe's detector and descriptors decode (Section 3.4 of the
// RIM paper: the student's VGG19 stream). A kept final pool whose output nobody reads (DeDoDe
// keeps features[:40] but discards the stride-16 map) is not run.
#pragma once

#include <torch/nn/module.h>
#include <torch/nn/modules/batchnorm.h>
#include <torch/nn/modules/container/modulelist.h>
#include <torch/nn/modules/container/sequential.h>
#include <torch/nn/modules/conv.h>
#include <torch/nn/pimpl.h>

#include <string>
#include <utility>
#include <vector>

namespace rim::nets {

struct VggOptions {
  int depth = 19;          // 11, 13, 16 or 19 (torchvision configs A, B, D, E)
  bool batch_norm = true;  // the -BN variant (vgg19_bn)
  // MaxPool2d layers kept in the stream: 4 gives DeDoDe's features[:N] (strides 1..8 returned),
  // 5 torchvision's full `features` (the stride-16 map is returned too).
  int num_pools = 4;
  bool classifier = false;             // add torchvision's avgpool + classifier (num_pools 5)
  int64_t num_classes = 1000;          // classifier output width
  std::string container = "features";  // name of the layer list: "features" or "layers"
  void Check() const;
};

// A convolution followed by a BatchNorm (eval statistics) as one convolution's weight and bias:
// scale = gamma / sqrt(var + eps), weight * scale, (bias - mean) * scale + beta.
std::pair<at::Tensor, at::Tensor> FoldedConvBatchNorm(const torch::nn::Conv2dImpl& conv,
                                                      const torch::nn::BatchNorm2dImpl& bn);

// Whether a pass of a module whose inference layout is `on` runs in it: eval mode, no autograd.
bool InInferenceLayout(const torch::nn::Module& module, bool on);

// The layer list of a config: channel counts, with -1 for "M" (torchvision's cfgs A/B/D/E).
std::vector<int> VggConfig(int depth);

class VggFeaturesImpl : public torch::nn::Module {
 public:
  explicit VggFeaturesImpl(const VggOptions& options = {});

  // image (B, 3, H, W) -> the input of each kept MaxPool2d, finest first:
  // (B, 64, H, W), (B, 128, H/2, W/2), (B, 256, H/4, W/4), (B, 512, H/8, W/8)[, (B, 512, H/16,
  // W/16)] (floor division at each pool); channels-last in the inference layout.
  std::vector<at::Tensor> forward(const at::Tensor& image);

  // torchvision's VGG.forward (features, adaptive avg-pool to 7x7, classifier): needs classifier.
  at::Tensor Classify(const at::Tensor& image);

  // Folds every BatchNorm (eval statistics) into the preceding conv for inference; the BN
  // modules stay registered (state_dict unchanged) but are skipped. Idempotent; call after
  // loading weights.
  void FoldBatchNorm();
  bool batch_norm_folded() const { return folded_; }

  // The inference layout (UseInferenceLayout in dedode.h): off by default.
  void set_inference_layout(bool on) { inference_layout_ = on; }

  const VggOptions& options() const { return options_; }
  // Channels of each returned map (64, 128, 256, 512[, 512]).
  std::vector<int64_t> out_channels() const;

 private:
  enum class Kind { kConv, kBatchNorm, kRelu, kPool };
  // The stream; with last_pool_out, the output of the final layer too.
  std::vector<at::Tensor> Run(const at::Tensor& image, at::Tensor* last_pool_out);
  VggOptions options_;
  torch::nn::ModuleList layers_{nullptr};
  std::vector<Kind> kinds_;
  std::vector<torch::nn::Conv2d> convs_;                 // by layer index (null where not a conv)
  std::vector<torch::nn::BatchNorm2d> norms_;            // by layer index (null where not a BN)
  std::vector<at::Tensor> folded_weight_, folded_bias_;  // by layer index, after FoldBatchNorm
  torch::nn::Sequential classifier_{nullptr};
  bool folded_ = false;
  bool inference_layout_ = false;
};
TORCH_MODULE(VggFeatures);

}  // namespace rim::nets
