#include "infer/nets/dedode_config.h"

#include <algorithm>
#include <cctype>
#include <map>
#include <nlohmann/json.hpp>
#include <set>

#include "data/core/check.h"
#include "data/core/strings.h"
#include "infer/weights/load.h"
#include "infer/weights/safetensors.h"
#include "infer/weights/state_dict.h"

namespace rim::nets {
namespace {

void CheckKeys(const nlohmann::json& j, const std::set<std::string>& known, const char* what) {
  RIM_CHECK(j.is_object()) << what << " config must be a JSON object, got " << j.dump();
  for (auto it = j.begin(); it != j.end(); ++it) {
    RIM_CHECK(known.count(it.key())) << what << " config: unknown key '" << it.key() << "'";
  }
}

template <typename T>
void Get(const nlohmann::json& j, const char* key, T& value) {
  if (j.contains(key)) value = j.at(key).get<T>();
}

}  // namespace

nlohmann::json DecoderStagesToJson(const std::vector<DecoderStage>& stages) {
  nlohmann::json a = nlohmann::json::array();
  for (const auto& s : stages) {
    const auto& r = s.refiner;
    a.push_back({{"scale", s.scale},
                 {"in_dim", r.in_dim},
                 {"hidden_dim", r.hidden_dim},
                 {"out_dim", r.out_dim},
                 {"dw", r.dw},
                 {"kernel_size", r.kernel_size},
                 {"hidden_blocks", r.hidden_blocks},
                 {"residual", r.residual}});
  }
  return a;
}

std::vector<DecoderStage> DecoderStagesFromJson(const nlohmann::json& j) {
  RIM_CHECK(j.is_array()) << "decoder stages must be a JSON array, got " << j.dump();
  std::vector<DecoderStage> stages;
  for (const auto& e : j) {
    CheckKeys(e,
              {"scale", "in_dim", "hidden_dim", "out_dim", "dw", "kernel_size", "hidden_blocks",
               "residual"},
              "decoder stage");
    DecoderStage s;
    RIM_CHECK(e.contains("scale")) << "decoder stage without a scale: " << e.dump();
    s.scale = e.at("scale").get<std::string>();
    Get(e, "in_dim", s.refiner.in_dim);
    Get(e, "hidden_dim", s.refiner.hidden_dim);
    Get(e, "out_dim", s.refiner.out_dim);
    Get(e, "dw", s.refiner.dw);
    Get(e, "kernel_size", s.refiner.kernel_size);
    Get(e, "hidden_blocks", s.refiner.hidden_blocks);
    Get(e, "residual", s.refiner.residual);
    s.refiner.Check();
    stages.push_back(s);
  }
  return stages;
}

nlohmann::json DedodeDescriptorOptionsToJson(const DedodeDescriptorOptions& o) {
  return {{"vgg_depth", o.vgg_depth},
          {"descriptor_dim", o.descriptor_dim},
          {"with_dinov2", o.with_dinov2},
          {"dinov2_dim", o.dinov2_dim},
          {"stages", DecoderStagesToJson(o.stages)}};
}

DedodeDescriptorOptions DedodeDescriptorOptionsFromJson(const nlohmann::json& j) {
  CheckKeys(j, {"vgg_depth", "descriptor_dim", "with_dinov2", "dinov2_dim", "stages"},
            "DeDoDe descriptor");
  DedodeDescriptorOptions o;
  try {
    Get(j, "vgg_depth", o.vgg_depth);
    Get(j, "descriptor_dim", o.descriptor_dim);
    Get(j, "with_dinov2", o.with_dinov2);
    Get(j, "dinov2_dim", o.dinov2_dim);
    if (j.contains("stages")) o.stages = DecoderStagesFromJson(j.at("stages"));
  } catch (const nlohmann::json::exception& e) {
    RIM_FAIL() << "DeDoDe descriptor config: wrong value type: " << e.what();
  }
  o.Check();
  return o;
}

nlohmann::json RimStudentOptionsToJson(const RimStudentOptions& o) {
  return {{"token_dim", o.token_dim},
          {"bridge", StudentBridgeName(o.bridge)},
          {"adapter_dim", o.adapter_dim},
          {"adapter_hidden", o.adapter_hidden},
          {"vgg_depth", o.vgg_depth},
          {"descriptor_dim", o.descriptor_dim},
          {"stages", DecoderStagesToJson(o.stages)}};
}

RimStudentOptions RimStudentOptionsFromJson(const nlohmann::json& j) {
  CheckKeys(j,
            {"token_dim", "bridge", "adapter_dim", "adapter_hidden", "vgg_depth", "descriptor_dim",
             "stages"},
            "RIM student");
  RimStudentOptions o;
  try {
    Get(j, "token_dim", o.token_dim);
    if (j.contains("bridge")) o.bridge = ParseStudentBridge(j.at("bridge").get<std::string>());
    Get(j, "adapter_dim", o.adapter_dim);
    Get(j, "adapter_hidden", o.adapter_hidden);
    Get(j, "vgg_depth", o.vgg_depth);
    Get(j, "descriptor_dim", o.descriptor_dim);
    if (j.contains("stages")) o.stages = DecoderStagesFromJson(j.at("stages"));
  } catch (const nlohmann::json::exception& e) {
    RIM_FAIL() << "RIM student config: wrong value type: " << e.what();
  }
  o.Check();
  return o;
}

DedodeDescriptorOptions DedodeDescriptorOptionsFromStateDict(const weights::TensorMap& state) {
  DedodeDescriptorOptions o;
  o.with_dinov2 = false;
  int convs = 0;
  for (const auto& [k, t] : state.items()) {
    if (StartsWith(k, "encoder.vgg.")) o.with_dinov2 = true;
    const bool enc = StartsWith(k, "encoder.layers.") || StartsWith(k, "encoder.vgg.layers.");
    if (enc && EndsWith(k, ".weight") && t.dim() == 4) ++convs;
  }
  static const std::map<int, int> depth_of = {{6, 11}, {8, 13}, {12, 19}};
  RIM_CHECK(depth_of.count(convs)) << "DeDoDe descriptor state dict: " << convs
                                   << " encoder convs match no VGG-BN stream (6, 8, 12)";
  o.vgg_depth = depth_of.at(convs);
  o.stages = DecoderStagesFromStateDict(state, "DeDoDe descriptor state dict");
  o.descriptor_dim = o.stages.back().refiner.out_dim - 1;  // the finest stage: descriptors + 1
  if (o.with_dinov2) o.dinov2_dim = o.stages.front().refiner.in_dim;
  o.Check();
  return o;
}

std::vector<DecoderStage> DecoderStagesFromStateDict(const weights::TensorMap& state,
                                                     const std::string& what) {
  const std::string p = "decoder.layers.";
  std::map<int, std::string> scales;  // numeric scale -> key (sorted ascending)
  for (const auto& name : state.Names()) {
    if (!StartsWith(name, p)) continue;
    const std::string scale = name.substr(p.size(), name.find('.', p.size()) - p.size());
    RIM_CHECK(!scale.empty() && std::all_of(scale.begin(), scale.end(), ::isdigit))
        << what << ": unexpected decoder key " << name;
    scales[std::stoi(scale)] = scale;
  }
  RIM_CHECK(!scales.empty()) << what << ": no decoder.layers.* keys (" << state.size()
                             << " tensors)";
  std::vector<DecoderStage> stages;
  for (auto it = scales.rbegin(); it != scales.rend(); ++it) {
    const std::string q = p + it->second + ".";
    const at::Tensor& in = state.At(q + "block1.0.weight");
    const at::Tensor& out = state.At(q + "out_conv.weight");
    DecoderStage s = MakeDecoderStage(it->second, in.size(1), in.size(0), out.size(0), 0);
    while (const at::Tensor* w = state.Find(
               q + "hidden_blocks." + std::to_string(s.refiner.hidden_blocks) + ".0.weight")) {
      s.refiner.kernel_size = w->size(-1);
      s.refiner.dw = w->size(1) == 1 && s.refiner.hidden_dim > 1;
      ++s.refiner.hidden_blocks;
    }
    stages.push_back(s);
  }
  return stages;
}

std::vector<DecoderStage> TinyDescriptorGStages(int64_t top_in, int64_t d) {
  auto stage = [](const char* scale, int64_t in, int64_t hidden, int64_t out) {
    DecoderStage s;
    s.scale = scale;
    s.refiner.in_dim = in;
    s.refiner.hidden_dim = hidden;
    s.refiner.out_dim = out;
    s.refiner.hidden_blocks = 2;
    s.refiner.residual = true;
    return s;
  };
  return {stage("14", top_in, 64, 32 + d), stage("8", 512 + 32, 64, 32 + d),
          stage("4", 256 + 32, 32, 16 + d), stage("2", 128 + 16, 16, 8 + d),
          stage("1", 64 + 8, 16, 1 + d)};
}

DedodeDescriptorOptions TinyDedodeDescriptorGOptions(int64_t dinov2_dim, int64_t descriptor_dim) {
  DedodeDescriptorOptions o;
  o.vgg_depth = 11;
  o.with_dinov2 = true;
  o.dinov2_dim = dinov2_dim;
  o.descriptor_dim = descriptor_dim;
  o.stages = TinyDescriptorGStages(dinov2_dim, descriptor_dim);
  return o;
}

RimStudentOptions TinyRimStudentOptions(int64_t token_dim, int64_t descriptor_dim) {
  RimStudentOptions o;
  o.token_dim = token_dim;
  o.vgg_depth = 11;
  o.descriptor_dim = descriptor_dim;
  o.stages = TinyDescriptorGStages(token_dim, descriptor_dim);
  return o;
}

void SaveRimStudent(const std::string& path, RimStudent& student,
                    const std::map<std::string, std::string>& extra_metadata) {
  std::map<std::string, std::string> meta = extra_metadata;
  meta["model"] = "rim.student";
  meta["config"] = RimStudentOptionsToJson(student->options()).dump();
  weights::WriteSafetensors(path, weights::StateDict(*student), meta);
}

RimStudent LoadRimStudent(const std::string& path) {
  weights::TensorFile f = weights::ReadTensorFile(path);
  auto it = f.metadata.find("config");
  RIM_CHECK(it != f.metadata.end())
      << path << ": not a RIM student checkpoint (no config in the metadata)";
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(it->second);
  } catch (const nlohmann::json::exception& e) {
    RIM_FAIL() << path << ": malformed config metadata: " << e.what();
  }
  RimStudent student(RimStudentOptionsFromJson(j));
  weights::LoadStateDict(*student, f.tensors);
  student->eval();
  return student;
}

}  // namespace rim::nets
