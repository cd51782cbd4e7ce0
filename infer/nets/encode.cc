#include "infer/nets/encode.h"

#include <torch/torch.h>

#include <nlohmann/json.hpp>

#include "data/core/check.h"
#include "data/core/progress.h"
#include "infer/core/device.h"
#include "infer/core/image.h"
#include "infer/core/precision.h"
#include "infer/weights/load.h"
#include "infer/weights/safetensors.h"
#include "infer/weights/state_dict.h"

namespace rim::nets {

void EncodeOptions::Check() const {
  RIM_CHECK(!weights.empty() || !model.empty())
      << "give --weights (a checkpoint) or --model (random weights, e.g. --model tiny)";
  RIM_CHECK(!images.empty()) << "--images is required";
  RIM_CHECK(!out.empty()) << "--out is required";
  RIM_CHECK(height > 0 && width > 0 && height % 14 == 0 && width % 14 == 0)
      << "input size must be a positive multiple of 14, got " << height << "x" << width;
  RIM_CHECK_GT(batch, 0) << "--batch must be positive";
}

VprModel BuildVprModel(const std::string& weights_path, const std::string& model, uint64_t seed) {
  if (weights_path.empty()) {
    torch::manual_seed(seed);
    VprModel m(VprModelConfig::Preset(model));
    auto vit = m->backbone()->model();
    InitDinoV2Weights(vit);
    m->eval();
    return m;
  }
  weights::TensorFile file = weights::ReadTensorFile(weights_path);
  weights::TensorMap state = weights::ExtractStateDict(file.tensors);
  VprModelConfig config;
  if (!model.empty()) {
    config = VprModelConfig::Preset(model);
  } else if (auto it = file.metadata.find("config"); it != file.metadata.end()) {
    config = VprModelConfig::FromJson(nlohmann::json::parse(it->second));
  } else {
    config = VprModelConfig::FromStateDict(state);
  }
  VprModel m(config);
  try {
    weights::LoadStateDict(*m, state);
  } catch (const Error& e) {
    RIM_FAIL() << "cannot load " << weights_path << ": " << e.what();
  }
  m->eval();
  return m;
}

EncodeResult EncodeFolder(const EncodeOptions& o) {
  o.Check();
  const c10::Device device = o.device;
  EncodeResult result;
  result.names = ListImages(o.images, o.recursive);
  RIM_CHECK(!result.names.empty()) << "no images (jpg, png, ...) in " << o.images;
  VprModel model = BuildVprModel(o.weights, o.model, o.seed);
  result.config = model->config();
  model->to(device);

  c10::InferenceMode inference;
  const Precision precision = o.precision;
  std::vector<at::Tensor> chunks;
  ProgressBar bar("encode", static_cast<int64_t>(result.names.size()), o.progress);
  const std::string dir = o.images;
  for (size_t begin = 0; begin < result.names.size(); begin += o.batch) {
    const size_t end = std::min(result.names.size(), begin + size_t(o.batch));
    std::vector<at::Tensor> images;
    for (size_t i = begin; i < end; ++i) {
      images.push_back(LoadNetworkImage(dir + "/" + result.names[i], o.height, o.width));
    }
    at::Tensor batch = torch::stack(images).to(device);
    AutocastGuard autocast(precision, device);
    chunks.push_back(model->forward(batch).to(torch::kCPU, torch::kFloat32));
    bar.Update(static_cast<int64_t>(end - begin));
  }
  bar.Finish();
  result.descriptors = torch::cat(chunks, 0);
  return result;
}

void WriteDescriptors(const std::string& path, const EncodeResult& r, const EncodeOptions& o) {
  weights::TensorMap tensors;
  tensors.Set("descriptors", r.descriptors.contiguous());
  std::map<std::string, std::string> meta;
  meta["images"] = nlohmann::json(r.names).dump();
  meta["image_dir"] = o.images;
  meta["height"] = std::to_string(o.height);
  meta["width"] = std::to_string(o.width);
  meta["weights"] = o.weights.empty() ? "random:" + o.model : o.weights;
  meta["config"] = r.config.ToJson().dump();
  weights::WriteSafetensors(path, tensors, meta);
}

}  // namespace rim::nets
