#include "infer/nets/rim_model.h"

#include <torch/torch.h>

#include <algorithm>
#include <cctype>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>

#include "data/core/check.h"
#include "data/core/strings.h"
#include "infer/nets/encode.h"
#include "infer/weights/load.h"
#include "infer/weights/safetensors.h"
#include "infer/weights/state_dict.h"

namespace rim::nets {
namespace {

// VGG depth from the number of convs kept in DeDoDe's features[:N] (4 blocks): 11 -> 6,
// 13 -> 8, 16 -> 10, 19 -> 12 (torchvision's configs A, B, D, E).
int VggDepthFromConvCount(int convs, const std::string& what) {
  switch (convs) {
    case 6:
      return 11;
    case 8:
      return 13;
    case 10:
      return 16;
    case 12:
      return 19;
    default:
      RIM_FAIL() << what << ": " << convs
                 << " convolutions in the VGG stream match no VGG-BN depth (6, 8, 10 or 12 "
                    "expected for VGG11/13/16/19)";
  }
}

int CountConvs(const weights::TensorMap& state, const std::string& prefix) {
  int convs = 0;
  for (const auto& [name, t] : state.items()) {
    if (StartsWith(name, prefix) && t.dim() == 4 && EndsWith(name, ".weight")) {
      ++convs;
    }
  }
  return convs;
}

}  // namespace

// ---------------------------------------------------------------------------------------------
// Options <-> JSON

nlohmann::json DedodeDetectorOptionsToJson(const DedodeDetectorOptions& o) {
  return nlohmann::json{{"vgg_depth", o.vgg_depth},
                        {"remove_borders", o.remove_borders},
                        {"stages", DecoderStagesToJson(o.stages)}};
}

DedodeDetectorOptions DedodeDetectorOptionsFromJson(const nlohmann::json& j) {
  DedodeDetectorOptions o;
  o.vgg_depth = j.value("vgg_depth", o.vgg_depth);
  o.remove_borders = j.value("remove_borders", o.remove_borders);
  if (j.contains("stages")) o.stages = DecoderStagesFromJson(j.at("stages"));
  o.Check();
  return o;
}

RimStudentOptions InferRimStudentOptions(const weights::TensorMap& state) {
  const std::string what = "RIM student checkpoint";
  RimStudentOptions o;
  o.vgg_depth = VggDepthFromConvCount(CountConvs(state, "encoder.vgg.layers."), what);
  o.stages = DecoderStagesFromStateDict(state, what);
  RIM_CHECK(o.stages.size() == 5 && o.stages.front().scale == "14")
      << what << ": decoder scales must be 14, 8, 4, 2, 1";
  const int64_t top_in = o.stages.front().refiner.in_dim;
  if (const at::Tensor* a = state.Find("adapter.0.weight")) {
    if (a->dim() == 4) {
      o.bridge = StudentBridge::kConvAdapter;
      o.token_dim = a->size(1);
    } else {
      o.bridge = StudentBridge::kMlpAdapter;
      o.token_dim = a->size(1);
      o.adapter_hidden = a->size(0);
    }
    o.adapter_dim = top_in;
  } else {
    o.bridge = StudentBridge::kNative768;
    o.token_dim = top_in;
  }
  // out_dim of a scale = descriptor channels + the context the next scale takes on top of its
  // VGG map (512, 256, 128, 64 channels for scales 8, 4, 2, 1).
  const int64_t next_in = o.stages[1].refiner.in_dim;
  o.descriptor_dim = o.stages[0].refiner.out_dim - (next_in - 512);
  RIM_CHECK_GT(o.descriptor_dim, 0) << what << ": cannot infer the descriptor width";
  o.Check();
  return o;
}

DedodeDetectorOptions InferDedodeDetectorOptions(const weights::TensorMap& state) {
  const std::string what = "DeDoDe detector checkpoint";
  DedodeDetectorOptions o;
  o.vgg_depth = VggDepthFromConvCount(CountConvs(state, "encoder.layers."), what);
  o.stages = DecoderStagesFromStateDict(state, what);
  o.Check();
  return o;
}

// ---------------------------------------------------------------------------------------------
// Config

void RimModelConfig::Check() const {
  retriever.Check();
  student.Check();
  detector.Check();
  RIM_CHECK_EQ(retriever.backbone.model.patch_size, 14)
      << "RIM model: the student decodes a stride-14 token grid, the backbone has "
      << retriever.backbone.model.patch_size << "-pixel patches";
  RIM_CHECK_EQ(student.token_dim, retriever.backbone.model.embed_dim)
      << "RIM model: the student takes " << student.token_dim
      << "-d tokens but the retriever's backbone is " << retriever.backbone.model.embed_dim
      << " wide";
}

RimModelConfig RimModelConfig::Paper() {
  RimModelConfig c;
  c.retriever = VprModelConfig::Paper();
  c.student.token_dim = c.retriever.backbone.model.embed_dim;
  c.student.stages = RimStudentNativeStages(c.student.token_dim);
  c.detector.stages = DedodeDetectorLStages();
  return c;
}

RimModelConfig RimModelConfig::Tiny() {
  RimModelConfig c;
  c.retriever = VprModelConfig::Tiny();
  const int64_t d = c.retriever.backbone.model.embed_dim;
  c.student = TinyRimStudentOptions(d, 256);
  c.detector.vgg_depth = 11;
  c.detector.stages = {
      MakeDecoderStage("8", 512, 32, 16 + 1, 1), MakeDecoderStage("4", 256 + 16, 16, 8 + 1, 1),
      MakeDecoderStage("2", 128 + 8, 8, 4 + 1, 1), MakeDecoderStage("1", 64 + 4, 8, 1 + 1, 1)};
  return c;
}

RimModelConfig RimModelConfig::Preset(const std::string& name) {
  if (name == "paper") return Paper();
  if (name == "tiny") return Tiny();
  RIM_FAIL() << "unknown RIM model preset '" << name << "' (expected paper or tiny)";
}

nlohmann::json RimModelConfig::ToJson() const {
  return nlohmann::json{{"retriever", retriever.ToJson()},
                        {"student", RimStudentOptionsToJson(student)},
                        {"detector", DedodeDetectorOptionsToJson(detector)}};
}

RimModelConfig RimModelConfig::FromJson(const nlohmann::json& j) {
  RIM_CHECK(j.is_object() && j.contains("retriever") && j.contains("student") &&
            j.contains("detector"))
      << "RIM model config needs retriever, student and detector objects, got " << j.dump();
  RimModelConfig c;
  c.retriever = VprModelConfig::FromJson(j.at("retriever"));
  c.student = RimStudentOptionsFromJson(j.at("student"));
  c.detector = DedodeDetectorOptionsFromJson(j.at("detector"));
  c.Check();
  return c;
}

// ---------------------------------------------------------------------------------------------
// Model

RimModelImpl::RimModelImpl(const RimModelConfig& config) : config_(config) {
  config_.Check();
  retriever_ = register_module("retriever", VprModel(config_.retriever));
  student_ = register_module("student", RimStudent(config_.student));
  detector_ = register_module("detector", DedodeDetector(config_.detector));
  // The constructors fill in default stage lists; keep what was built.
  config_.student = student_->options();
  config_.detector = detector_->options();
}

RimOutput RimModelImpl::forward(const at::Tensor& images, int64_t num_keypoints, bool describe) {
  RIM_CHECK(images.dim() == 4 && images.size(1) == 3 && images.size(2) % 14 == 0 &&
            images.size(3) % 14 == 0)
      << "RIM model input must be (B, 3, H, W) with H, W multiples of 14, got " << images.sizes();
  RIM_CHECK_GE(num_keypoints, 0) << "num_keypoints must be >= 0";
  RimOutput out;
  // F_B(I): the one backbone pass; both heads read the same tensors (Eq. 4).
  const BackboneOutput tokens = retriever_->backbone()->forward(images);
  out.global = retriever_->aggregator()->forward(tokens.features, tokens.token);
  out.dense = student_->forward(images, tokens.features);
  if (num_keypoints > 0) {
    Detections d = detector_->DetectFromLogits(detector_->forward(images), num_keypoints);
    out.keypoints = d.keypoints;
    out.scores = d.confidence;
    if (describe) out.descriptors = SampleDescriptors(out.dense, out.keypoints);
  }
  return out;
}

// ---------------------------------------------------------------------------------------------
// Building, saving, loading

namespace {

weights::TensorFile ReadPart(const std::string& path) {
  try {
    return weights::ReadTensorFile(path);
  } catch (const Error& e) {
    RIM_FAIL() << "cannot read " << path << ": " << e.what();
  }
}

// The part's tensors: a training checkpoint's model level, then `prefix` stripped when every
// relevant key carries it (a RimModel file holds student.*, detector.*).
weights::TensorMap PartState(const weights::TensorMap& tensors, const std::string& prefix,
                             const std::string& probe) {
  weights::TensorMap state = weights::ExtractStateDict(tensors);
  if (!state.Contains(probe) && state.Contains(prefix + probe)) {
    return state.WithPrefixStripped(prefix);
  }
  return state;
}

template <typename Options>
Options PartOptions(const weights::TensorFile& file, const weights::TensorMap& state,
                    const std::string& part, Options (*from_json)(const nlohmann::json&),
                    Options (*infer)(const weights::TensorMap&)) {
  if (auto it = file.metadata.find("config"); it != file.metadata.end()) {
    nlohmann::json j = nlohmann::json::parse(it->second, nullptr, false);
    if (j.is_object() && j.contains(part)) return from_json(j.at(part));  // a RimModel file
    if (j.is_object() && j.contains("stages")) return from_json(j);
  }
  return infer(state);
}

void LoadPart(torch::nn::Module& module, const weights::TensorMap& state, const std::string& path,
              const std::string& part) {
  try {
    weights::LoadStateDict(module, state);
  } catch (const Error& e) {
    RIM_FAIL() << "cannot load the " << part << " from " << path << ": " << e.what();
  }
}

}  // namespace

RimModel BuildRimModel(const RimModelSources& sources) {
  RimModelConfig config = RimModelConfig::Preset(sources.preset);
  VprModel retriever = BuildVprModel(sources.retriever,
                                     sources.retriever.empty() ? sources.preset : "", sources.seed);
  config.retriever = retriever->config();

  weights::TensorFile student_file, detector_file;
  weights::TensorMap student_state, detector_state;
  if (!sources.student.empty()) {
    student_file = ReadPart(sources.student);
    student_state =
        PartState(student_file.tensors, "student.", "decoder.layers.14.block1.0.weight");
    config.student =
        PartOptions<RimStudentOptions>(student_file, student_state, "student",
                                       &RimStudentOptionsFromJson, &InferRimStudentOptions);
  } else {
    config.student.token_dim = config.retriever.backbone.model.embed_dim;
    if (config.student.bridge == StudentBridge::kNative768) {
      config.student.stages.front().refiner.in_dim = config.student.token_dim;
    }
  }
  if (!sources.detector.empty()) {
    detector_file = ReadPart(sources.detector);
    detector_state =
        PartState(detector_file.tensors, "detector.", "decoder.layers.8.block1.0.weight");
    config.detector = PartOptions<DedodeDetectorOptions>(detector_file, detector_state, "detector",
                                                         &DedodeDetectorOptionsFromJson,
                                                         &InferDedodeDetectorOptions);
  }
  config.Check();

  torch::manual_seed(sources.seed);
  RimModel model(config);
  {
    torch::NoGradGuard no_grad;
    // The retriever was built (and loaded or initialised) on its own: copy it in by name.
    weights::TensorMap retriever_state = weights::StateDict(*retriever);
    weights::LoadStateDict(*model->retriever(), retriever_state);
  }
  if (!sources.student.empty()) {
    LoadPart(*model->student(), student_state, sources.student, "student");
  }
  if (!sources.detector.empty()) {
    LoadPart(*model->detector(), detector_state, sources.detector, "detector");
  }
  model->eval();
  UseInferenceLayout(*model);
  return model;
}

void SaveRimModel(const RimModel& model, const std::string& path) {
  weights::TensorMap state = weights::StateDict(*model);
  std::map<std::string, std::string> meta;
  meta["format"] = "rim_model";
  meta["config"] = model->config().ToJson().dump();
  weights::WriteSafetensors(path, state, meta);
}

bool IsRimModelFile(const std::string& path) {
  // Only the safetensors header: 8-byte little-endian length, then the JSON.
  std::ifstream in(path, std::ios::binary);
  unsigned char len[8];
  if (!in.read(reinterpret_cast<char*>(len), 8)) return false;
  uint64_t n = 0;
  for (int i = 7; i >= 0; --i) n = (n << 8) | len[i];
  if (n == 0 || n > (uint64_t{1} << 26)) return false;
  std::string header(n, '\0');
  if (!in.read(header.data(), static_cast<std::streamsize>(n))) return false;
  nlohmann::json j = nlohmann::json::parse(header, nullptr, false);
  if (j.is_discarded() || !j.contains("__metadata__")) return false;
  const nlohmann::json& meta = j["__metadata__"];
  return meta.is_object() && meta.value("format", std::string()) == "rim_model";
}

RimModel LoadRimModel(const std::string& path) {
  weights::TensorFile file = ReadPart(path);
  auto format = file.metadata.find("format");
  auto config = file.metadata.find("config");
  RIM_CHECK(format != file.metadata.end() && format->second == "rim_model" &&
            config != file.metadata.end())
      << path << " is not a RIM model file (no \"format\": \"rim_model\" metadata); build one "
      << "from parts with BuildRimModel / rim export --retriever --student --detector";
  nlohmann::json j = nlohmann::json::parse(config->second, nullptr, false);
  RIM_CHECK(!j.is_discarded()) << path << ": the metadata config is not valid JSON";
  RimModel model(RimModelConfig::FromJson(j));
  LoadPart(*model, file.tensors, path, "RIM model");
  model->eval();
  UseInferenceLayout(*model);
  return model;
}

}  // namespace rim::nets
