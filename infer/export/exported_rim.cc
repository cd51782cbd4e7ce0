#include "infer/export/exported_rim.h"

#include <torch/csrc/jit/api/module.h>
#include <torch/csrc/jit/frontend/tracer.h>
#include <torch/csrc/jit/serialization/import.h>
#include <torch/torch.h>
#include <torch/version.h>

#include <algorithm>
#include <filesystem>

#include "data/core/check.h"
#include "data/core/fs.h"
#include "infer/core/device.h"
#include "infer/core/image.h"
#include "infer/retrieval/index.h"
#include "infer/weights/state_dict.h"

#ifndef RIM_VERSION_STR
#define RIM_VERSION_STR "unknown"
#endif

namespace rim::deploy {
namespace {

constexpr const char* kMetadataFile = "rim.json";
constexpr const char* kMetadataAttr = "rim_metadata";
constexpr const char* kCalibrationFile = "calibration.json";

// Attribute names cannot hold dots; a parameter "a.b.0.c" becomes "a__b__0__c".
std::string AttributeName(const std::string& key) {
  std::string out;
  for (char c : key) {
    if (c == '.') {
      out += "__";
    } else {
      out += c;
    }
  }
  return out;
}

// The first line of a c10::Error (the rest is a C++ stack trace).
std::string FirstLine(const std::string& what) {
  const size_t end = what.find('\n');
  return end == std::string::npos ? what : what.substr(0, end);
}

std::vector<std::string> OutputNames(const ExportOptions& o) {
  std::vector<std::string> names = {"global"};
  if (o.dense) names.push_back("dense");
  if (o.num_keypoints > 0) {
    names.push_back("keypoints");
    names.push_back("scores");
    if (o.describe) names.push_back("descriptors");
  }
  return names;
}

}  // namespace

void ExportOptions::Check() const {
  RIM_CHECK(height > 0 && width > 0 && height % 14 == 0 && width % 14 == 0)
      << "export size must be a positive multiple of 14, got " << height << "x" << width;
  RIM_CHECK_GT(batch, 0) << "export batch must be positive";
  RIM_CHECK(num_keypoints >= 0 && num_keypoints <= int64_t(height) * width)
      << "num_keypoints must lie in 0.." << int64_t(height) * width << ", got " << num_keypoints;
}

nlohmann::json ExportInfo::ToJson() const {
  nlohmann::json j{{"format", format},
                   {"format_version", format_version},
                   {"rim_version", rim_version},
                   {"torch_version", torch_version},
                   {"input",
                    {{"batch", batch},
                     {"channels", 3},
                     {"height", height},
                     {"width", width},
                     {"layout", "NCHW float32 RGB, (x / 255 - mean) / std"}}},
                   {"mean", mean},
                   {"std", std},
                   {"num_keypoints", num_keypoints},
                   {"outputs", outputs},
                   {"keypoints", keypoints},
                   {"model_config", model_config}};
  if (!weights_fingerprint.empty()) j["weights_fingerprint"] = weights_fingerprint;
  return j;
}

ExportInfo ExportInfo::FromJson(const nlohmann::json& j) {
  RIM_CHECK(j.is_object() && j.value("format", std::string()) == "rim_export")
      << "not a RIM export: metadata format is '"
      << (j.is_object() ? j.value("format", std::string()) : std::string()) << "'";
  ExportInfo info;
  try {
    info.format_version = j.at("format_version").get<int>();
    RIM_CHECK_EQ(info.format_version, 1)
        << "RIM export format version " << info.format_version << " is not supported (1 is)";
    info.rim_version = j.value("rim_version", std::string());
    info.torch_version = j.value("torch_version", std::string());
    const auto& in = j.at("input");
    info.batch = in.at("batch").get<int>();
    info.height = in.at("height").get<int>();
    info.width = in.at("width").get<int>();
    info.mean = j.at("mean").get<std::array<float, 3>>();
    info.std = j.at("std").get<std::array<float, 3>>();
    info.num_keypoints = j.at("num_keypoints").get<int64_t>();
    info.outputs = j.at("outputs").get<std::vector<std::string>>();
    info.keypoints = j.value("keypoints", info.keypoints);
    info.model_config = j.at("model_config");
    info.weights_fingerprint = j.value("weights_fingerprint", std::string());
  } catch (const nlohmann::json::exception& e) {
    RIM_FAIL() << "RIM export metadata is incomplete: " << e.what();
  }
  return info;
}

std::string RimWeightsFingerprint(nets::RimModel& model) {
  const weights::TensorMap state = weights::StateDict(*model);
  return retrieval::FingerprintTensors(state.items(), model->config().ToJson().dump());
}

ExportInfo ExportRimModel(nets::RimModel& model, const ExportOptions& options,
                          const std::string& path) {
  options.Check();
  model->eval();
  ExportInfo info;
  info.rim_version = RIM_VERSION_STR;
  info.torch_version = TORCH_VERSION;
  info.height = options.height;
  info.width = options.width;
  info.batch = options.batch;
  info.num_keypoints = options.num_keypoints;
  std::copy(std::begin(kImageNetMean), std::end(kImageNetMean), info.mean.begin());
  std::copy(std::begin(kImageNetStd), std::end(kImageNetStd), info.std.begin());
  info.outputs = OutputNames(options);
  info.model_config = model->config().ToJson();
  info.weights_fingerprint = RimWeightsFingerprint(model);
  const std::string metadata = info.ToJson().dump(1);

  // The module the trace reads its weights from: the very tensors of `model`, as attributes.
  torch::jit::Module module(c10::QualifiedName("__torch__.rim.RimModelExport"),
                            std::make_shared<torch::jit::CompilationUnit>(),
                            /*shouldMangle=*/true);
  module.register_attribute("training", c10::BoolType::get(), false);
  module.register_attribute(kMetadataAttr, c10::StringType::get(), metadata);
  for (const auto& p : model->named_parameters()) {
    module.register_parameter(AttributeName(p.key()), p.value(), /*is_buffer=*/false);
  }
  for (const auto& b : model->named_buffers()) {
    module.register_buffer(AttributeName(b.key()), b.value());
  }

  const std::vector<int64_t> shape = {options.batch, 3, options.height, options.width};
  torch::NoGradGuard no_grad;
  torch::manual_seed(0);
  at::Tensor example = torch::randn(shape);
  const bool describe = options.describe && options.num_keypoints > 0;
  auto traced_fn = [&](torch::jit::Stack inputs) -> torch::jit::Stack {
    nets::RimOutput out = model->forward(inputs.at(0).toTensor(), options.num_keypoints, describe);
    std::vector<c10::IValue> values = {out.global};
    if (options.dense) values.push_back(out.dense);
    if (options.num_keypoints > 0) {
      values.push_back(out.keypoints);
      values.push_back(out.scores);
      if (describe) values.push_back(out.descriptors);
    }
    return {c10::ivalue::Tuple::create(std::move(values))};
  };
  std::shared_ptr<torch::jit::Graph> graph;
  try {
    auto traced = torch::jit::tracer::trace(
        {example}, traced_fn, [](const at::Tensor&) { return std::string(); },
        /*strict=*/true, /*force_outplace=*/false, &module, {"images"});
    graph = traced.first->graph;
  } catch (const c10::Error& e) {
    RIM_FAIL() << "tracing the RIM model failed: " << FirstLine(e.what());
  }
  torch::jit::Function* fn = module._ivalue()->compilation_unit()->create_function(
      c10::QualifiedName(*module.type()->name(), "forward"), graph);
  module.type()->addMethod(fn);

  torch::jit::Module frozen = torch::jit::freeze(module, std::vector<std::string>{kMetadataAttr},
                                                 options.optimize_numerics);
  torch::jit::ExtraFilesMap extra{{kMetadataFile, metadata}};
  if (!options.calibration_json.empty()) extra[kCalibrationFile] = options.calibration_json;
  WriteFileAtomic(path, [&](std::ostream& out) { frozen.save(out, extra); });
  return info;
}

// ---------------------------------------------------------------------------------------------

struct ExportedRimModel::Impl {
  torch::jit::Module module;
  c10::Device device{c10::kCPU};
};

ExportedRimModel::~ExportedRimModel() = default;
ExportedRimModel::ExportedRimModel(ExportedRimModel&&) noexcept = default;
ExportedRimModel& ExportedRimModel::operator=(ExportedRimModel&&) noexcept = default;

ExportedRimModel::ExportedRimModel(const std::string& path, c10::Device device)
    : impl_(std::make_unique<Impl>()) {
  RIM_CHECK(std::filesystem::exists(path)) << "exported RIM archive " << path << " does not exist";
  RIM_CHECK(std::filesystem::path(path).extension() != ".onnx")
      << path << " is an ONNX export (rim export --format onnx): run it with ONNX Runtime or "
      << "TensorRT (README, \"ONNX export\"); rim's own commands take the TorchScript archive "
      << "or the RimModel checkpoint";
  impl_->device = device;
  // The trace records the device of factory ops (grids, Gaussian taps) as constants: an archive
  // traced on the CPU runs on the CPU.
  RIM_CHECK(impl_->device.is_cpu())
      << "exported RIM archives are traced on the CPU and run there; got device " << device;
  torch::jit::ExtraFilesMap extra{{kMetadataFile, ""}, {kCalibrationFile, ""}};
  try {
    impl_->module = torch::jit::load(path, impl_->device, extra);
  } catch (const c10::Error& e) {
    RIM_FAIL() << "cannot load exported RIM archive " << path
               << " (corrupt or not a TorchScript archive): " << FirstLine(e.what());
  } catch (const std::exception& e) {
    RIM_FAIL() << "cannot load exported RIM archive " << path
               << " (corrupt or not a TorchScript archive): " << FirstLine(e.what());
  }
  RIM_CHECK(!extra[kMetadataFile].empty())
      << path << " is a TorchScript archive but not a RIM export (no extra/" << kMetadataFile
      << "); write one with `rim export`";
  nlohmann::json j = nlohmann::json::parse(extra[kMetadataFile], nullptr, false);
  RIM_CHECK(!j.is_discarded()) << path << ": extra/" << kMetadataFile << " is not valid JSON";
  try {
    info_ = ExportInfo::FromJson(j);
  } catch (const Error& e) {
    RIM_FAIL() << path << ": " << e.what();
  }
  calibration_json_ = extra[kCalibrationFile];
  impl_->module.eval();
}

nets::RimOutput ExportedRimModel::forward(const at::Tensor& images) {
  RIM_CHECK(images.dim() == 4 && images.size(0) == info_.batch && images.size(1) == 3 &&
            images.size(2) == info_.height && images.size(3) == info_.width)
      << "the exported RIM graph takes (" << info_.batch << ", 3, " << info_.height << ", "
      << info_.width << ") images (its size is fixed at export), got " << images.sizes();
  c10::IValue result;
  try {
    result = impl_->module.forward({images.to(impl_->device, torch::kFloat)});
  } catch (const c10::Error& e) {
    RIM_FAIL() << "running the exported RIM graph failed: " << FirstLine(e.what());
  }
  RIM_CHECK(result.isTuple()) << "the exported RIM graph did not return a tuple";
  const std::vector<c10::IValue> values = result.toTupleRef().elements().vec();
  RIM_CHECK_EQ(values.size(), info_.outputs.size())
      << "the exported RIM graph returned " << values.size() << " outputs, its metadata names "
      << info_.outputs.size();
  nets::RimOutput out;
  for (size_t i = 0; i < values.size(); ++i) {
    const std::string& name = info_.outputs[i];
    const at::Tensor t = values[i].toTensor();
    if (name == "global")
      out.global = t;
    else if (name == "dense")
      out.dense = t;
    else if (name == "keypoints")
      out.keypoints = t;
    else if (name == "scores")
      out.scores = t;
    else if (name == "descriptors")
      out.descriptors = t;
    else
      RIM_FAIL() << "exported RIM graph: unknown output '" << name << "'";
  }
  return out;
}

}  // namespace rim::deploy
