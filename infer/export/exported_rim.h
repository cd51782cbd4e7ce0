// The deployable RIM graph (Section 3.4, Eq. 4 of the RIM paper): one frozen TorchScript archive,
// traced from our C++ RimModel at a fixed input size, that maps an image batch to the global
// descriptor, the dense descriptor map (optional), the keypoints, their scores and the descriptors
// at the keypoints.
//
// How it is built: a torch::jit::Module gets every parameter and buffer of the RimModel as an
// attribute; RimModel::forward is traced with that module as `self`, so weight reads become
// attribute reads; the traced graph becomes its `forward`; torch::jit::freeze then inlines the
// weights as constants and folds what depends only on them (the positional embedding interpolated
// to the export size, the BatchNorms into the convolutions). Shapes — batch, height, width and the
// number of keypoints — are fixed at export; other sizes are refused by the loader.
//
// Inside the archive (a zip): the graph and its constants, plus extra/rim.json (ExportInfo: input
// size, ImageNet mean/std, output names in order, model config, the weights' fingerprint,
// versions), also kept as the string attribute `rim_metadata` of the module, and, when the export
// carries one (rim export --calibration), extra/calibration.json: the per-pose confidence
// calibration of rim calibrate (infer/localize/confidence.h), which rim localize uses when it is
// given no --calibration. This library keeps that file as text; the command checks it.
//
// Python (not tested here; Python torch is not installed on the build machine):
//   import json, torch
//   extra = {"rim.json": ""}
//   m = torch.jit.load("rim.pt", _extra_files=extra)   # CPU archive
//   info = json.loads(extra["rim.json"])              # or json.loads(m.rim_metadata)
//   x = (rgb01 - torch.tensor(info["mean"]).view(1, 3, 1, 1)) / torch.tensor(info["std"]).view(1,
//   3, 1, 1) outputs = dict(zip(info["outputs"], m(x)))        # global, dense, keypoints, scores,
//   descriptors
#pragma once

#include <c10/core/Device.h>

#include <array>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "infer/nets/rim_model.h"

namespace rim::deploy {

struct ExportOptions {
  int height = 322;               // input height (multiple of 14), fixed in the graph
  int width = 322;                // input width (multiple of 14)
  int batch = 1;                  // images per call, fixed in the graph
  int64_t num_keypoints = 2000;   // detector top-k; 0 exports global + dense only
  bool dense = true;              // also output the dense descriptor map (B, C, H, W)
  bool describe = true;           // output descriptors at the keypoints (needs num_keypoints > 0)
  bool optimize_numerics = true;  // torch::jit::freeze's folding (conv-BN, conv-add, ...)
  // A confidence calibration (JSON text of rim calibrate) to carry: extra/calibration.json of the
  // archive, metadata_props "rim.calibration.json" of an ONNX file; empty: none.
  std::string calibration_json;
  void Check() const;
};

// What travels in the archive (extra/rim.json).
struct ExportInfo {
  std::string format = "rim_export";
  int format_version = 1;
  std::string rim_version;    // the project version that wrote it
  std::string torch_version;  // LibTorch it was traced with
  int height = 0, width = 0, batch = 0;
  int64_t num_keypoints = 0;
  std::array<float, 3> mean{}, std{};  // ImageNet statistics to normalise RGB in [0, 1] with
  std::vector<std::string> outputs;    // the forward's tuple, in order
  nlohmann::json model_config;         // RimModelConfig::ToJson()
  // retrieval::FingerprintTensors of the model's state dict and config, as the rim backend
  // fingerprints a RimModel checkpoint: the same weights give the same value from the checkpoint
  // and from its export (empty in archives written before it was recorded).
  std::string weights_fingerprint;
  std::string keypoints = "normalised (x, y) in [-1, 1], pixel centres at (i + 0.5)";

  nlohmann::json ToJson() const;
  static ExportInfo FromJson(const nlohmann::json& j);  // refuses other formats / versions
};

// The fingerprint ExportInfo::weights_fingerprint records for `model`.
std::string RimWeightsFingerprint(nets::RimModel& model);

// Traces `model` (left unchanged, eval mode) at the options' size, freezes it and writes the
// archive atomically. Returns the metadata written.
ExportInfo ExportRimModel(nets::RimModel& model, const ExportOptions& options,
                          const std::string& path);

// The archive, loaded with torch::jit::load, behind the same output struct as nets::RimModel so
// a localizer can run from either with the same results.
class ExportedRimModel {
 public:
  // Throws rim::Error naming the file when it is missing, not a TorchScript archive, corrupt, or
  // not a RIM export. CPU only: the trace keeps the device of its factory ops.
  explicit ExportedRimModel(const std::string& path, c10::Device device = c10::kCPU);
  ~ExportedRimModel();
  ExportedRimModel(ExportedRimModel&&) noexcept;
  ExportedRimModel& operator=(ExportedRimModel&&) noexcept;

  // images: (batch, 3, height, width) ImageNet-normalised, exactly the export size.
  nets::RimOutput forward(const at::Tensor& images);
  const ExportInfo& info() const { return info_; }
  // The calibration the archive carries (extra/calibration.json), as text; empty when none.
  const std::string& calibration_json() const { return calibration_json_; }

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
  ExportInfo info_;
  std::string calibration_json_;
};

}  // namespace rim::deploy
