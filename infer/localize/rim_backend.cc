// The "rim" backend: one shared forward of nets::RimModel (infer/nets/rim_model.h) gives the
// global descriptor, the dense descriptor map and the keypoints (Eq. (1) of the RIM paper); the
// keypoint descriptors are the dense map sampled at the keypoints. Dual-softmax matching.
#include <torch/torch.h>

#include <nlohmann/json.hpp>

#include "data/core/check.h"
#include "infer/core/device.h"
#include "infer/core/image.h"
#include "infer/localize/features.h"
#include "infer/nets/rim_model.h"
#include "infer/weights/state_dict.h"

namespace rim::localize {
namespace {

class RimBackend : public FeatureBackend {
 public:
  explicit RimBackend(const BackendOptions& o) : options_(o), device_(ParseDevice(o.device)) {
    if (!o.rim_model.empty()) {
      model_ = nets::LoadRimModel(o.rim_model);
    } else {
      nets::RimModelSources s;
      s.retriever = o.retriever;
      s.detector = o.detector;
      s.preset = o.rim_preset;
      s.seed = o.seed;
      model_ = nets::BuildRimModel(s);
    }
    model_->eval();
    model_->to(device_);
    const weights::TensorMap state = weights::StateDict(*model_);
    fingerprint_ = retrieval::FingerprintTensors(state.items(), model_->config().ToJson().dump());
  }
  retrieval::IndexIdentity Identity() const override {
    nlohmann::json c = {{"kind", "rim"}, {"num_keypoints", options_.num_keypoints},
                        {"input", {options_.width, options_.height}}, {"model", options_.rim_model}};
    return {"rim", retrieval::Fingerprint(fingerprint_ + c.dump()), c.dump()};
  }
  ImageFeatures Extract(const at::Tensor& rgb) override {
    torch::NoGradGuard ng;
    ImageFeatures f;
    f.height = static_cast<int>(rgb.size(1));
    f.width = static_cast<int>(rgb.size(2));
    const at::Tensor x =
        NormalizeImageNet(ResizeImage(rgb, options_.height, options_.width)).unsqueeze(0).to(device_);
    const nets::RimOutput out = model_->forward(x, options_.num_keypoints, /*describe=*/true);
    f.global = out.global[0].to(torch::kCPU, torch::kFloat).contiguous();
    f.keypoints = NormalizedToPixels(out.keypoints[0].to(torch::kCPU, torch::kFloat), f.width, f.height).contiguous();
    f.scores = out.scores[0].to(torch::kCPU, torch::kFloat).contiguous();
    f.descriptors = out.descriptors[0].to(torch::kCPU, torch::kFloat).contiguous();
    return f;
  }
  MatchPairs Match(const ImageFeatures& q, const retrieval::ViewFeatures& r) override {
    return DualSoftmaxPairs(q, r, options_.dual_softmax);
  }

 private:
  BackendOptions options_;
  torch::Device device_;
  nets::RimModel model_{nullptr};
  std::string fingerprint_;
};

}  // namespace

std::unique_ptr<FeatureBackend> MakeRimBackend(const BackendOptions& options) {
  return std::make_unique<RimBackend>(options);
}

}  // namespace rim::localize
