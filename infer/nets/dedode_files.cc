#include "infer/nets/dedode_files.h"

#include <torch/torch.h>

#include <nlohmann/json.hpp>

#include "data/core/check.h"
#include "infer/nets/dedode_config.h"
#include "infer/nets/rim_model.h"
#include "infer/nets/vpr_model.h"
#include "infer/weights/load.h"
#include "infer/weights/state_dict.h"

namespace rim::nets {
namespace {

weights::TensorFile ReadOrFail(const std::string& path, const char* what) {
  try {
    return weights::ReadTensorFile(path);
  } catch (const Error& e) {
    RIM_FAIL() << "cannot read the " << what << " " << path << ": " << e.what();
  }
  return {};
}

// The metadata "config" as JSON (null when absent); malformed JSON is an error naming the file.
nlohmann::json MetadataConfig(const weights::TensorFile& f, const std::string& path) {
  auto it = f.metadata.find("config");
  if (it == f.metadata.end()) return nullptr;
  nlohmann::json j = nlohmann::json::parse(it->second, nullptr, /*allow_exceptions=*/false);
  RIM_CHECK(!j.is_discarded()) << path << ": malformed config metadata (not JSON)";
  RIM_CHECK(j.is_object()) << path << ": config metadata must be a JSON object, got " << j.dump();
  return j;
}

weights::TensorMap WithoutPrefix(const weights::TensorMap& m, const std::string& prefix) {
  weights::TensorMap out;
  for (const auto& [k, t] : m.items()) {
    if (k.rfind(prefix, 0) != 0) out.Set(k, t);
  }
  return out;
}

void LoadOrFail(torch::nn::Module& m, const weights::TensorMap& state, const std::string& path,
                const char* what) {
  try {
    weights::LoadStateDict(m, state);
  } catch (const Error& e) {
    RIM_FAIL() << "cannot load the " << what << " from " << path << ": " << e.what();
  }
}

}  // namespace

DescriptorWithVit LoadDedodeDescriptorFile(const std::string& path,
                                           const std::string& dinov2_path) {
  const weights::TensorFile f = ReadOrFail(path, "DeDoDe descriptor");
  const weights::TensorMap state = weights::ExtractStateDict(f.tensors);
  weights::TensorMap vit_state = state.WithPrefixStripped("dinov2.");
  const weights::TensorMap desc_state = WithoutPrefix(state, "dinov2.");
  DedodeDescriptorOptions o;
  std::optional<DinoV2Config> vit_config;
  const nlohmann::json j = MetadataConfig(f, path);
  try {
    if (j.is_object() && j.contains("descriptor")) {
      o = DedodeDescriptorOptionsFromJson(j.at("descriptor"));
      if (j.contains("dinov2")) vit_config = DinoV2Config::FromJson(j.at("dinov2"));
    } else if (j.is_object() && j.contains("stages")) {
      o = DedodeDescriptorOptionsFromJson(j);
    } else {
      o = DedodeDescriptorOptionsFromStateDict(desc_state);
    }
  } catch (const Error& e) {
    RIM_FAIL() << path << ": bad descriptor config: " << e.what();
  }
  DescriptorWithVit out;
  out.descriptor = DedodeDescriptor(o);
  LoadOrFail(*out.descriptor, desc_state, path, "descriptor");
  out.descriptor->eval();
  if (!o.with_dinov2) return out;
  std::string vit_path = path;
  if (vit_state.empty() && !dinov2_path.empty()) {
    const weights::TensorFile v = ReadOrFail(dinov2_path, "DINOv2");
    vit_state = weights::ExtractStateDict(v.tensors);
    const nlohmann::json vj = MetadataConfig(v, dinov2_path);
    if (!vit_config && vj.is_object())
      vit_config = DinoV2Config::FromJson(vj.contains("dinov2") ? vj.at("dinov2") : vj);
    vit_path = dinov2_path;
  }
  if (vit_state.empty()) return out;
  if (!vit_config) vit_config = InferDinoV2Config(vit_state);
  out.vit = DinoVisionTransformer(*vit_config);
  LoadOrFail(*out.vit, vit_state, vit_path, "DINOv2");
  out.vit->eval();
  return out;
}

DedodeDetector LoadDedodeDetectorFile(const std::string& path) {
  const weights::TensorFile f = ReadOrFail(path, "DeDoDe detector");
  weights::TensorMap state = weights::ExtractStateDict(f.tensors);
  const nlohmann::json j = MetadataConfig(f, path);
  if (j.is_object() && j.contains("detector"))
    state = state.WithPrefixStripped("detector.");  // a RimModel file
  DedodeDetectorOptions o;
  try {
    if (j.is_object() && j.contains("detector")) {
      o = DedodeDetectorOptionsFromJson(j.at("detector"));
    } else if (j.is_object() && j.contains("stages")) {
      o = DedodeDetectorOptionsFromJson(j);
    } else {
      o = InferDedodeDetectorOptions(state);
    }
  } catch (const Error& e) {
    RIM_FAIL() << path << ": bad detector config: " << e.what();
  }
  DedodeDetector d(o);
  LoadOrFail(*d, state, path, "detector");
  d->eval();
  return d;
}

}  // namespace rim::nets
