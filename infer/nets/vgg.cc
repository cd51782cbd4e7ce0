#include "infer/nets/vgg.h"

#include <ATen/record_function.h>

#include <torch/torch.h>

#include "data/core/check.h"

namespace rim::nets {

std::vector<int> VggConfig(int depth) {
  constexpr int M = -1;
  switch (depth) {
    case 11:
      return {64, M, 128, M, 256, 256, M, 512, 512, M, 512, 512, M};
    case 13:
      return {64, 64, M, 128, 128, M, 256, 256, M, 512, 512, M, 512, 512, M};
    case 16:
      return {64, 64, M, 128, 128, M, 256, 256, 256, M, 512, 512, 512, M, 512, 512, 512, M};
    case 19:
      return {64,  64,  M,   128, 128, M,   256, 256, 256, 256, M,
              512, 512, 512, 512, M,   512, 512, 512, 512, M};
    default:
      RIM_FAIL() << "VGG depth must be 11, 13, 16 or 19, got " << depth;
  }
}

void VggOptions::Check() const {
  VggConfig(depth);
  RIM_CHECK(num_pools >= 1 && num_pools <= 5) << "VGG num_pools must be in 1..5, got " << num_pools;
  RIM_CHECK(!classifier || num_pools == 5) << "the VGG classifier needs all 5 pools";
  RIM_CHECK_GT(num_classes, 0) << "VGG num_classes must be positive";
  RIM_CHECK(!container.empty()) << "VGG container name is empty";
}

VggFeaturesImpl::VggFeaturesImpl(const VggOptions& options) : options_(options) {
  options_.Check();
  layers_ = torch::nn::ModuleList();
  int64_t in = 3;
  int pools = 0;
  for (int c : VggConfig(options_.depth)) {
    if (pools == options_.num_pools) break;
    if (c < 0) {
      layers_->push_back(torch::nn::MaxPool2d(torch::nn::MaxPool2dOptions(2).stride(2)));
      kinds_.push_back(Kind::kPool);
      ++pools;
      continue;
    }
    layers_->push_back(torch::nn::Conv2d(torch::nn::Conv2dOptions(in, c, 3).padding(1)));
    kinds_.push_back(Kind::kConv);
    if (options_.batch_norm) {
      layers_->push_back(torch::nn::BatchNorm2d(c));
      kinds_.push_back(Kind::kBatchNorm);
    }
    layers_->push_back(torch::nn::ReLU(torch::nn::ReLUOptions(true)));
    kinds_.push_back(Kind::kRelu);
    in = c;
  }
  convs_.resize(kinds_.size(), nullptr);
  norms_.resize(kinds_.size(), nullptr);
  for (size_t i = 0; i < kinds_.size(); ++i) {
    if (kinds_[i] == Kind::kConv)
      convs_[i] = torch::nn::Conv2d(layers_->ptr<torch::nn::Conv2dImpl>(i));
    if (kinds_[i] == Kind::kBatchNorm)
      norms_[i] = torch::nn::BatchNorm2d(layers_->ptr<torch::nn::BatchNorm2dImpl>(i));
  }
  register_module(options_.container, layers_);
  if (options_.classifier) {
    classifier_ = torch::nn::Sequential(
        torch::nn::Linear(512 * 7 * 7, 4096), torch::nn::ReLU(torch::nn::ReLUOptions(true)),
        torch::nn::Dropout(0.5), torch::nn::Linear(4096, 4096),
        torch::nn::ReLU(torch::nn::ReLUOptions(true)), torch::nn::Dropout(0.5),
        torch::nn::Linear(4096, options_.num_classes));
    register_module("classifier", classifier_);
  }
}

std::vector<int64_t> VggFeaturesImpl::out_channels() const {
  std::vector<int64_t> out;
  int64_t c = 3;
  for (size_t i = 0; i < kinds_.size(); ++i) {
    if (kinds_[i] == Kind::kConv) c = convs_[i]->options.out_channels();
    if (kinds_[i] == Kind::kPool) out.push_back(c);
  }
  return out;
}

std::pair<at::Tensor, at::Tensor> FoldedConvBatchNorm(const torch::nn::Conv2dImpl& conv,
                                                      const torch::nn::BatchNorm2dImpl& bn) {
  at::Tensor scale = bn.weight / torch::sqrt(bn.running_var + bn.options.eps());
  return {conv.weight * scale.view({-1, 1, 1, 1}), (conv.bias - bn.running_mean) * scale + bn.bias};
}

bool InInferenceLayout(const torch::nn::Module& module, bool on) {
  return on && !module.is_training() && !at::GradMode::is_enabled();
}

void VggFeaturesImpl::FoldBatchNorm() {
  if (folded_ || !options_.batch_norm) return;
  torch::NoGradGuard no_grad;
  folded_weight_.assign(kinds_.size(), at::Tensor());
  folded_bias_.assign(kinds_.size(), at::Tensor());
  for (size_t i = 0; i + 1 < kinds_.size(); ++i) {
    if (kinds_[i] != Kind::kConv || kinds_[i + 1] != Kind::kBatchNorm) continue;
    std::tie(folded_weight_[i], folded_bias_[i]) = FoldedConvBatchNorm(*convs_[i], *norms_[i + 1]);
  }
  folded_ = true;
}

std::vector<at::Tensor> VggFeaturesImpl::forward(const at::Tensor& image) {
  RECORD_USER_SCOPE("rim::vgg");
  return Run(image, nullptr);
}

std::vector<at::Tensor> VggFeaturesImpl::Run(const at::Tensor& image, at::Tensor* last_pool_out) {
  RIM_CHECK(image.dim() == 4 && image.size(1) == 3)
      << "VGG expects images (B, 3, H, W), got " << image.sizes();
  std::vector<at::Tensor> feats;
  at::Tensor x = InInferenceLayout(*this, inference_layout_)
                     ? image.contiguous(at::MemoryFormat::ChannelsLast)
                     : image;
  const bool eval_folded = folded_ && !is_training();
  for (size_t i = 0; i < kinds_.size(); ++i) {
    switch (kinds_[i]) {
      case Kind::kConv:
        if (eval_folded && folded_weight_[i].defined()) {
          x = torch::conv2d(x, folded_weight_[i], folded_bias_[i], /*stride=*/{1, 1},
                            /*padding=*/{1, 1}, /*dilation=*/{1, 1});
          ++i;  // the BatchNorm is inside the folded conv
        } else {
          x = convs_[i]->forward(x);
        }
        break;
      case Kind::kBatchNorm:
        x = norms_[i]->forward(x);
        break;
      case Kind::kRelu:
        x = torch::relu_(x);
        break;
      case Kind::kPool:
        feats.push_back(x);
        // The last pool's output is only needed by the classifier.
        if (i + 1 == kinds_.size() && !last_pool_out) return feats;
        x = torch::max_pool2d(x, 2, 2);
        break;
    }
  }
  if (last_pool_out) *last_pool_out = x;
  return feats;
}

at::Tensor VggFeaturesImpl::Classify(const at::Tensor& image) {
  RIM_CHECK(options_.classifier) << "VGG built without its classifier";
  at::Tensor x;
  Run(image, &x);
  x = torch::adaptive_avg_pool2d(x, {7, 7}).flatten(1);
  return classifier_->forward(x);
}

}  // namespace rim::nets
