// The RIM inference model (Section 3.4 of the RIM paper, Eq. (4), the shared single-image
// computation graph): one DINOv2-B backbone forward gives the token field F_B(I), which the SALAD
// head A_phi aggregates into the global descriptor g(I) and the student decoder Psi_psi turns,
// together with the VGG19 detail stream V_omega, into the dense local-descriptor map D(I); the
// frozen DeDoDe L-upright detector H_eta gives the keypoints K(I), and d(I) = S(D(I), K(I)) samples
// D at K.
//
//   RimModel model = nets::BuildRimModel({.retriever = "dino_salad.ckpt",
//                                         .student = "student.safetensors",
//                                         .detector = "dedode_detector_L.pth"});
//   c10::InferenceMode guard;
//   RimOutput out = model->forward(images, 2000);  // images: (B, 3, H, W) ImageNet-normalised
//
// Parameter names: retriever.* (the VprModel: retriever.backbone.model.*, retriever.aggregator.*),
// student.* (RimStudent: student.encoder.vgg.*, student.decoder.*, student.adapter.*) and
// detector.* (DedodeDetector: detector.encoder.*, detector.decoder.*), so each part's official or
// own checkpoint loads under its prefix, and our one-file checkpoint (safetensors, the config JSON
// in the metadata under "config") loads in Python with a plain prefix split.
#pragma once

#include <torch/nn/module.h>
#include <torch/nn/pimpl.h>

#include <nlohmann/json_fwd.hpp>
#include <string>

#include "infer/nets/dedode.h"
#include "infer/nets/dedode_config.h"
#include "infer/nets/rim_student.h"
#include "infer/nets/vpr_model.h"
#include "infer/weights/tensor_map.h"

namespace rim::nets {

struct RimModelConfig {
  VprModelConfig retriever;        // DINOv2 backbone + SALAD (the global branch)
  RimStudentOptions student;       // VGG stream + decoder on the shared tokens (the local branch)
  DedodeDetectorOptions detector;  // DeDoDe keypoint detector (L-upright in the paper)

  // student.token_dim == the backbone width, 14-pixel patches, each part's own checks.
  void Check() const;
  // ViT-B/14 + SALAD (dino_salad), the native-768 ~5.6 M-parameter decoder on VGG19-BN, detector L.
  static RimModelConfig Paper();
  // The tiny retriever (64-wide ViT), TinyRimStudentOptions (the distillation trainer's tiny
  // student) and a small detector on VGG11-BN, for tests and the synthetic-world demo.
  static RimModelConfig Tiny();
  // "paper" or "tiny".
  static RimModelConfig Preset(const std::string& name);

  // {"retriever": VprModelConfig, "student": ..., "detector": ...}; FromJson checks the result.
  nlohmann::json ToJson() const;
  static RimModelConfig FromJson(const nlohmann::json& j);
};

// What one forward returns. Keypoints are normalised (x, y) in [-1, 1] with pixel centres at
// (i + 0.5), i.e. x = (2 col + 1) / W - 1 (DESIGN.md); infer/nets/keypoints.h converts them to
// pixels.
struct RimOutput {
  at::Tensor global;       // (B, D) L2-normalised SALAD descriptor, exactly VprModel's
  at::Tensor dense;        // (B, C, H, W) dense local descriptors (C = 256), not normalised
  at::Tensor keypoints;    // (B, N, 2) float32, descending score; undefined when N = 0
  at::Tensor scores;       // (B, N) detector confidence (coverage-weighted); undefined when N = 0
  at::Tensor descriptors;  // (B, N, C) dense sampled at the keypoints (bilinear); when requested
};

class RimModelImpl : public torch::nn::Module {
 public:
  explicit RimModelImpl(const RimModelConfig& config);

  // images: (B, 3, H, W) ImageNet-normalised, H and W multiples of 14. Runs the backbone once.
  // num_keypoints = 0 skips the detector (global + dense only). With describe, the dense map is
  // sampled at the keypoints (DedodeDescriptor::Describe's grid_sample).
  RimOutput forward(const at::Tensor& images, int64_t num_keypoints, bool describe = true);

  const RimModelConfig& config() const { return config_; }
  VprModel retriever() const { return retriever_; }
  RimStudent student() const { return student_; }
  DedodeDetector detector() const { return detector_; }

 private:
  RimModelConfig config_;
  VprModel retriever_{nullptr};
  RimStudent student_{nullptr};
  DedodeDetector detector_{nullptr};
};
TORCH_MODULE(RimModel);

// Where each part's weights come from. An empty path leaves that part randomly initialised (the
// DINOv2 with InitDinoV2Weights, the rest with LibTorch's defaults, seeded), shaped by `preset`.
struct RimModelSources {
  std::string retriever;         // dino_salad.ckpt, or our VprModel safetensors (rim train)
  std::string student;           // RimStudent weights: ours (config in metadata) or shape-inferred
  std::string detector;          // dedode_detector_L.pth, or a safetensors of the same keys
  std::string preset = "paper";  // shapes of the parts without weights
  uint64_t seed = 0;
};
// Each part's config comes from its file (metadata, else the tensor shapes); the assembled
// config is checked (the student must take the backbone's width). Returns the model in eval mode,
// in the inference layout (UseInferenceLayout).
RimModel BuildRimModel(const RimModelSources& sources);

// One safetensors file: every tensor of the state dict, metadata "config" (RimModelConfig JSON)
// and "format" = "rim_model". Written atomically.
void SaveRimModel(const RimModel& model, const std::string& path);
// Reads SaveRimModel's file (strict by-name load). Eval mode, inference layout, CPU.
RimModel LoadRimModel(const std::string& path);
// True when the file carries RimModel's metadata (format "rim_model").
bool IsRimModelFile(const std::string& path);

// JSON of the detector's options (the student's and descriptors' are in dedode_config.h), same
// layout: {"vgg_depth", "remove_borders", "stages": [stage...]}.
nlohmann::json DedodeDetectorOptionsToJson(const DedodeDetectorOptions& options);
DedodeDetectorOptions DedodeDetectorOptionsFromJson(const nlohmann::json& j);

// Options from the keys and shapes of a RimStudent state dict (encoder.vgg.*, decoder.*,
// adapter.*) or a DeDoDe detector's (encoder.layers.*, decoder.*). Refiners are assumed
// residual, as in the model zoo.
RimStudentOptions InferRimStudentOptions(const weights::TensorMap& state);
DedodeDetectorOptions InferDedodeDetectorOptions(const weights::TensorMap& state);

}  // namespace rim::nets
