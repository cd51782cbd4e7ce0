// DeDoDe keypoint detector and descriptors (Edstedt et al., "DeDoDe: Detect, Don't Describe",
// 3DV 2024; DeDoDe v2 for detector L), as used by the RIM paper (Section 3.4): the frozen
// detector H_eta (L-upright) gives the keypoints, the DeDoDe-G descriptor is the distillation
// teacher, and its decoder layout is the template of the RIM student decoder.
//
// Module and parameter names equal the official checkpoints (dedode_detector_L.pth,
// dedode_descriptor_B.pth, dedode_descriptor_G.pth):
//   encoder.layers.N.*                      VGG encoder (B, detector)   — torchvision indices
//   encoder.vgg.layers.N.*                  VGG encoder of G (the DINOv2 is not in the file)
//   decoder.layers.<scale>.block1.{0,1,3}.* ConvRefiner per scale ("14", "8", "4", "2", "1")
//   decoder.layers.<scale>.hidden_blocks.K.{0,1,3}.*, decoder.layers.<scale>.out_conv.*
#pragma once

#include <torch/nn/module.h>
#include <torch/nn/modules/container/moduledict.h>
#include <torch/nn/modules/container/modulelist.h>
#include <torch/nn/modules/container/sequential.h>
#include <torch/nn/modules/conv.h>
#include <torch/nn/pimpl.h>

#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "infer/nets/dinov2.h"
#include "infer/nets/vgg.h"

namespace rim::nets {

// DeDoDe.decoder.ConvRefiner:
//   block1 = Conv1x1(in, hidden) + BN + ReLU + Conv1x1(hidden, hidden)
//   hidden_blocks = K x [Conv k x k (depthwise when dw, padding k/2) + BN + ReLU + Conv1x1]
//   x = hidden_blocks(x0); x = (x + x0) / 1.4 when residual; out = Conv1x1(hidden, out).
struct ConvRefinerOptions {
  int64_t in_dim = 6;
  int64_t hidden_dim = 16;
  int64_t out_dim = 2;
  bool dw = true;           // depthwise hidden convs (groups = hidden_dim)
  int64_t kernel_size = 5;  // odd
  int64_t hidden_blocks = 5;
  bool residual = false;  // the model zoo sets true
  void Check() const;
};

class ConvRefinerImpl : public torch::nn::Module {
 public:
  explicit ConvRefinerImpl(const ConvRefinerOptions& options);
  at::Tensor forward(const at::Tensor& feats);
  const ConvRefinerOptions& options() const { return options_; }
  // The inference layout (UseInferenceLayout): off by default.
  void set_inference_layout(bool on) { inference_layout_ = on; }

 private:
  ConvRefinerOptions options_;
  bool inference_layout_ = false;
  torch::nn::Sequential block1{nullptr};
  torch::nn::ModuleList hidden_blocks{nullptr};  // of Sequential(conv, BN, ReLU, conv)
  std::vector<torch::nn::Sequential> blocks_;    // the same modules, typed
  torch::nn::Conv2d out_conv{nullptr};
};
TORCH_MODULE(ConvRefiner);

// One decoder scale: the ModuleDict key ("8" = stride 8, "14" = the DINOv2 grid) and its refiner.
// The inference layout of every VGG stream and DeDoDe decoder inside `module`. On, their
// inference passes (eval mode, no autograd) run channels-last (oneDNN's own layout on the CPU, so
// no reorder around each convolution; the tensor cores' on CUDA) and the decoders fold their
// BatchNorms into the convolutions: 18 % of the fp32 RimModel encode and 31 % of the bf16 one on
// the project's machine (docs/benchmarks.md). The deployment paths switch it on (BuildRimModel,
// LoadRimModel, the separate backend, `rim match`); training, its validations and everything
// else keep the reference implementations' layout, so trained weights stay bit for bit those of
// the earlier code. Outputs agree to float rounding (the parity tests hold either way).
void UseInferenceLayout(torch::nn::Module& module, bool on = true);

struct DecoderStage {
  std::string scale;
  ConvRefinerOptions refiner;
};
// The stage every official DeDoDe decoder uses: a residual ConvRefiner in -> hidden -> out with
// `hidden_blocks` hidden blocks (3x3, not depthwise).
DecoderStage MakeDecoderStage(const std::string& scale, int64_t in, int64_t hidden, int64_t out,
                              int64_t hidden_blocks);

// DeDoDe.decoder.Decoder: a ModuleDict `layers` of ConvRefiners in coarse-to-fine key order.
// Each scale's output splits into num_prototypes logits (or descriptor channels) and context;
// the next scale gets cat(features, upsampled context).
class DecoderImpl : public torch::nn::Module {
 public:
  DecoderImpl(const std::vector<DecoderStage>& stages, int64_t num_prototypes);
  // (logits, context) of one scale; `context` may be undefined (the coarsest scale).
  std::pair<at::Tensor, at::Tensor> forward(const at::Tensor& features, const at::Tensor& context,
                                            const std::string& scale);
  const std::vector<std::string>& scales() const { return scales_; }
  int64_t num_prototypes() const { return num_prototypes_; }

 private:
  torch::nn::ModuleDict layers{nullptr};
  std::vector<std::string> scales_;
  int64_t num_prototypes_;
};
TORCH_MODULE(Decoder);

// ---------------------------------------------------------------------------------------------
// Detector.

struct DedodeDetectorOptions {
  int vgg_depth = 19;                // encoder VGG(size) with BatchNorm: 11, 13 or 19
  std::vector<DecoderStage> stages;  // empty: detector L's ("8", "4", "2", "1"), 8 hidden blocks
  bool remove_borders = false;       // zero the 4-pixel frame of the score map (detector L: false)
  void Check() const;
};
// model_zoo.dedode_detector_L's decoder (v2 weights): hidden 512/256/128/64, 8 hidden blocks.
std::vector<DecoderStage> DedodeDetectorLStages();
// model_zoo.dedode_detector_B's decoder: hidden 512/256/64/32, 5 hidden blocks.
std::vector<DecoderStage> DedodeDetectorBStages();

// Keypoints of a batch: normalised (x, y) pixel centres in [-1, 1] (x = -1 + (2 col + 1) / W as
// torch.linspace(-1 + 1/W, 1 - 1/W, W) computes it), descending score order.
struct Detections {
  at::Tensor keypoints;   // (B, N, 2) float32
  at::Tensor confidence;  // (B, N) the coverage-weighted score at each keypoint
  at::Tensor indices;     // (B, N) int64 row * W + col
  at::Tensor keypoint_p;  // (B, H, W) image-wide softmax of the logits (before re-weighting)
  at::Tensor scoremap;    // (B, H, W) after the coverage re-weighting
};

// DeDoDe's sample_keypoints(use_nms=False, sample_topk=True, increase_coverage=True) on a
// probability map p (B, H, W): density = separable zero-padded 51-tap Gaussian (w = exp(-t^2),
// t = linspace(-2, 2, 51)) of (p + 1e-6) * 1e4; score = p * (density + 1e-8)^-1/2; top-k.
Detections SampleKeypointsTopK(const at::Tensor& keypoint_p, int64_t num_keypoints,
                               bool remove_borders = false);

// Normalised pixel-centre grid of an H x W map: (H * W, 2) (x, y), row-major.
at::Tensor NormalizedPixelGrid(int64_t height, int64_t width, const at::TensorOptions& options);

class DedodeDetectorImpl : public torch::nn::Module {
 public:
  explicit DedodeDetectorImpl(const DedodeDetectorOptions& options = {});
  // ImageNet-normalised images (B, 3, H, W) -> keypoint logits (B, 1, H, W), float32.
  at::Tensor forward(const at::Tensor& image);
  // detect(): image-wide softmax over all pixels, coverage re-weighting, top-N (deterministic).
  Detections Detect(const at::Tensor& image, int64_t num_keypoints);
  // Same, from logits already computed by forward().
  Detections DetectFromLogits(const at::Tensor& logits, int64_t num_keypoints) const;

  VggFeatures encoder() const { return encoder_; }
  Decoder decoder() const { return decoder_; }
  const DedodeDetectorOptions& options() const { return options_; }

 private:
  DedodeDetectorOptions options_;
  VggFeatures encoder_{nullptr};
  Decoder decoder_{nullptr};
};
TORCH_MODULE(DedodeDetector);

// ---------------------------------------------------------------------------------------------
// Descriptors.

// Computes the frozen ViT's patch-token map (B, C, H/14, W/14) of an image batch — the stride-14
// input of DeDoDe-G's "14" scale. G's DINOv2 lives outside the descriptor's state_dict (the
// official code hides it in a Python list), so it is attached, not owned.
using PatchTokenFn = std::function<at::Tensor(const at::Tensor& image)>;

struct DedodeDescriptorOptions {
  int vgg_depth = 19;                // encoder VGG(size) with BatchNorm
  std::vector<DecoderStage> stages;  // empty: descriptor B's
  int64_t descriptor_dim = 256;      // NUM_PROTOTYPES
  // G: the encoder is VGG_DINOv2 (keys encoder.vgg.*) and stages start with "14".
  bool with_dinov2 = false;
  int64_t dinov2_dim = 1024;  // the ViT's width (ViT-L/14: 1024); used by the G stages
  void Check() const;
};
// model_zoo.dedode_descriptor_B's decoder.
std::vector<DecoderStage> DedodeDescriptorBStages();
// model_zoo.dedode_descriptor_G's decoder; the "14" refiner's input is the ViT width.
std::vector<DecoderStage> DedodeDescriptorGStages(int64_t dinov2_dim = 1024);
DedodeDescriptorOptions DedodeDescriptorBOptions();
DedodeDescriptorOptions DedodeDescriptorGOptions(int64_t dinov2_dim = 1024);

// DeDoDe-G's encoder: `vgg` (keys encoder.vgg.layers.N.*) plus the attached frozen ViT.
class VggDinov2EncoderImpl : public torch::nn::Module {
 public:
  VggDinov2EncoderImpl(int vgg_depth);
  VggFeatures vgg{nullptr};
};
TORCH_MODULE(VggDinov2Encoder);

class DedodeDescriptorImpl : public torch::nn::Module {
 public:
  explicit DedodeDescriptorImpl(
      const DedodeDescriptorOptions& options = DedodeDescriptorBOptions());
  // Dense descriptors (B, 256, H, W) float32 of ImageNet-normalised images. G needs H and W
  // divisible by 14 and an attached ViT.
  at::Tensor forward(const at::Tensor& image);
  // Dense descriptors from precomputed encoder features: the VGG maps (finest first) and, for G,
  // the patch-token map (B, C, H/14, W/14).
  at::Tensor Decode(const std::vector<at::Tensor>& vgg_features, const at::Tensor& tokens);
  // describe_keypoints: bilinear grid_sample (align_corners false, zero padding) of the dense
  // map at normalised keypoints (B, N, 2) -> (B, N, 256), not normalised.
  at::Tensor Describe(const at::Tensor& image, const at::Tensor& keypoints);

  // G only: the frozen ViT (kept alive, never part of this module's parameters) and how to get
  // its patch-token map.
  void AttachDinov2(std::shared_ptr<torch::nn::Module> model, PatchTokenFn patch_tokens);
  bool has_dinov2() const { return static_cast<bool>(patch_tokens_); }
  at::Tensor PatchTokens(const at::Tensor& image) const;

  VggFeatures vgg() const { return vgg_; }
  Decoder decoder() const { return decoder_; }
  const DedodeDescriptorOptions& options() const { return options_; }

 private:
  DedodeDescriptorOptions options_;
  VggFeatures vgg_{nullptr};             // encoder (B) or encoder.vgg (G)
  VggDinov2Encoder g_encoder_{nullptr};  // G only
  Decoder decoder_{nullptr};
  std::shared_ptr<torch::nn::Module> dinov2_;
  PatchTokenFn patch_tokens_;
};
TORCH_MODULE(DedodeDescriptor);

// Attaches a DINOv2 ViT to descriptor G the way FrozenDINOv2 uses it: forward_features of the
// input cast to the ViT's dtype, x_norm_patchtokens permuted to (B, C, H/14, W/14), float32.
void AttachDinov2(DedodeDescriptor& descriptor, DinoVisionTransformer vit);

// Samples a dense map (B, C, H, W) at normalised keypoints (B, N, 2): (B, N, C).
at::Tensor SampleDescriptors(const at::Tensor& dense, const at::Tensor& keypoints);

}  // namespace rim::nets
