// Shared by the DeDoDe parity components: case.json config -> module options, and by-name
// weight loading (float16 fixture weights upcast to float32).
#pragma once

#include <torch/torch.h>

#include <algorithm>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "infer/nets/dedode.h"
#include "data/core/check.h"
#include "infer/weights/tensor_map.h"

namespace rim::parity {

// VGG depth of a DeDoDe encoder config ({class: DeDoDe.encoder.VGG19} or {class: ...VGG, args:
// {size: "11"}}; VGG_DINOv2 reads args.vgg_kwargs.size).
inline int DedodeVggDepth(const nlohmann::json& encoder) {
  const std::string cls = encoder.value("class", "");
  if (cls == "DeDoDe.encoder.VGG19") return 19;
  const nlohmann::json args = encoder.value("args", nlohmann::json::object());
  const nlohmann::json& vgg = args.contains("vgg_kwargs") ? args.at("vgg_kwargs") : args;
  const nlohmann::json size = vgg.value("size", nlohmann::json("19"));
  return size.is_string() ? std::stoi(size.get<std::string>()) : size.get<int>();
}

// The decoder's ConvRefiners from config.decoder.layers, coarse to fine.
inline std::vector<nets::DecoderStage> DedodeStages(const nlohmann::json& decoder) {
  std::vector<nets::DecoderStage> stages;
  for (auto it = decoder.at("layers").begin(); it != decoder.at("layers").end(); ++it) {
    const auto& a = it.value().at("args");
    nets::DecoderStage s;
    s.scale = it.key();
    s.refiner.in_dim = a.at("in_dim");
    s.refiner.hidden_dim = a.at("hidden_dim");
    s.refiner.out_dim = a.at("out_dim");
    s.refiner.dw = a.value("dw", true);
    s.refiner.kernel_size = a.value("kernel_size", 5);
    s.refiner.hidden_blocks = a.value("hidden_blocks", 5);
    s.refiner.residual = a.value("residual", false);
    stages.push_back(s);
  }
  // nlohmann::json sorts keys; the official ModuleDict runs coarse to fine.
  std::sort(stages.begin(), stages.end(),
            [](const auto& x, const auto& y) { return std::stoi(x.scale) > std::stoi(y.scale); });
  return stages;
}

// Loads `map` into `module` by name, strictly: every parameter and buffer present with its
// shape, no extra key. (A local helper so the parity cases do not wait on the shared loader.)
inline void LoadStrict(torch::nn::Module& module, const weights::TensorMap& map) {
  torch::NoGradGuard no_grad;
  size_t used = 0;
  auto load = [&](const std::string& key, at::Tensor& dst) {
    const at::Tensor* src = map.Find(key);
    RIM_CHECK(src) << "weights lack " << key << " (" << map.size() << " tensors in the file)";
    RIM_CHECK(src->sizes() == dst.sizes())
        << key << ": file has shape " << src->sizes() << ", module " << dst.sizes();
    dst.copy_(src->to(dst.scalar_type()));
    ++used;
  };
  for (auto& p : module.named_parameters()) load(p.key(), p.value());
  for (auto& b : module.named_buffers()) load(b.key(), b.value());
  RIM_CHECK(used == map.size()) << "weights have " << map.size() - used
                                << " tensors the module does not";
}

}  // namespace rim::parity
