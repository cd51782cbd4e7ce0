// The "rim" backend: one shared forward of nets::RimModel (infer/nets/rim_model.h) gives the
// global descriptor, the dense descriptor map and the keypoints (Eq. 4 of the RIM paper); the
// keypoint descriptors are the dense map sampled at the keypoints. Dual-softmax matching.
// The model comes from a checkpoint (a RimModel safetensors, or parts) or from the frozen archive
// of `rim export` (a .pt file): the same forward, so the same features up to float rounding; the
// archive fixes the input size and the number of keypoints it was exported with.
#include <torch/torch.h>

#include <chrono>
#include <nlohmann/json.hpp>
#include <spdlog/spdlog.h>

#include "data/core/fs.h"

#include "data/core/check.h"
#include "infer/core/device.h"
#include "infer/core/image.h"
#include "infer/core/precision.h"
#include "infer/export/exported_rim.h"
#include "infer/localize/features.h"
#include "infer/nets/rim_model.h"
#include "infer/weights/state_dict.h"

namespace rim::localize {
namespace {

class RimBackend : public FeatureBackend {
 public:
  explicit RimBackend(const BackendOptions& o) : options_(o), device_(o.device) {
    if (IsArchive(o.rim_model)) {
      exported_ = std::make_unique<deploy::ExportedRimModel>(o.rim_model, o.device);
      const deploy::ExportInfo& info = exported_->info();
      RIM_CHECK(info.num_keypoints > 0 && info.batch == 1)
          << o.rim_model
          << ": the archive must be exported with keypoints and batch 1 to localize (has "
          << info.num_keypoints << " keypoints, batch " << info.batch << ")";
      if (options_.height != info.height || options_.width != info.width ||
          options_.num_keypoints != info.num_keypoints) {
        spdlog::info("rim: {} fixes the input at {}x{} with {} keypoints", o.rim_model, info.width,
                     info.height, info.num_keypoints);
      }
      options_.height = info.height;
      options_.width = info.width;
      options_.num_keypoints = info.num_keypoints;
      fingerprint_ = retrieval::Fingerprint(ReadFileToString(o.rim_model));
      weights_fingerprint_ = info.weights_fingerprint;
      return;
    }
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
    weights_fingerprint_ = fingerprint_;  // deploy::RimWeightsFingerprint's value
  }
  retrieval::IndexIdentity Identity() const override {
    nlohmann::json c = {{"kind", "rim"},
                        {"num_keypoints", options_.num_keypoints},
                        {"input", {options_.width, options_.height}},
                        {"model", options_.rim_model}};
    if (options_.precision != Precision::kFloat32)
      c["precision"] = PrecisionName(options_.precision);
    return {"rim", retrieval::Fingerprint(fingerprint_ + c.dump()), c.dump()};
  }
  std::map<std::string, std::string> ModelDescription() const override {
    if (weights_fingerprint_.empty()) return {};  // an archive that does not record it
    return RimModelDescription(weights_fingerprint_, options_.width, options_.height,
                               options_.num_keypoints, PrecisionName(options_.precision));
  }
  std::string CarriedCalibration() const override {
    return exported_ ? exported_->calibration_json() : std::string();
  }
  ImageFeatures Extract(const at::Tensor& rgb) override {
    torch::NoGradGuard ng;
    ImageFeatures f;
    f.height = static_cast<int>(rgb.size(1));
    f.width = static_cast<int>(rgb.size(2));
    const auto t0 = std::chrono::steady_clock::now();
    const at::Tensor x = NormalizeImageNet(ResizeImage(rgb, options_.height, options_.width))
                             .unsqueeze(0)
                             .to(device_);
    f.preprocess_ms =
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
    AutocastGuard autocast(options_.precision, device_);
    const nets::RimOutput out = exported_
                                    ? exported_->forward(x)
                                    : model_->forward(x, options_.num_keypoints, /*describe=*/true);
    RIM_CHECK(out.descriptors.defined()) << "rim: the model gives no descriptors at its keypoints "
                                         << "(export it without --no-describe)";
    f.global = out.global[0].to(torch::kCPU, torch::kFloat).contiguous();
    f.keypoints =
        NormalizedToPixels(out.keypoints[0].to(torch::kCPU, torch::kFloat), f.width, f.height)
            .contiguous();
    f.scores = out.scores[0].to(torch::kCPU, torch::kFloat).contiguous();
    f.descriptors = out.descriptors[0].to(torch::kCPU, torch::kFloat).contiguous();
    if (options_.refine_px > 0) {
      RIM_CHECK(out.dense.defined())
          << "rim: --refine-px needs the dense descriptor map, which " << options_.rim_model
          << " does not output (export it without --no-dense)";
      f.dense = out.dense[0].to(torch::kCPU, torch::kFloat).permute({1, 2, 0}).contiguous();
      f.refine_px = options_.refine_px;
    }
    return f;
  }
  MatchPairs Match(const ImageFeatures& q, const retrieval::ViewFeatures& r) override {
    return DualSoftmaxPairs(q, r, options_.dual_softmax);
  }

 private:
  BackendOptions options_;
  AutocastCacheScope autocast_cache_{options_.precision};  // the weights cast once, not per query
  torch::Device device_;
  static bool IsArchive(const std::string& path) {
    return path.size() > 3 && path.compare(path.size() - 3, 3, ".pt") == 0;
  }
  nets::RimModel model_{nullptr};
  std::unique_ptr<deploy::ExportedRimModel> exported_;
  std::string fingerprint_;
  std::string weights_fingerprint_;
};

}  // namespace

std::map<std::string, std::string> RimModelDescription(const std::string& weights_fingerprint,
                                                       int width, int height, int64_t num_keypoints,
                                                       const std::string& precision) {
  return {{"weights", weights_fingerprint},
          {"input", std::to_string(width) + "x" + std::to_string(height)},
          {"keypoints", std::to_string(num_keypoints)},
          {"precision", precision}};
}

std::unique_ptr<FeatureBackend> MakeRimBackend(const BackendOptions& options) {
  return std::make_unique<RimBackend>(options);
}

}  // namespace rim::localize
