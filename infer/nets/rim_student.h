// The RIM student's local branch (Section 3.4 of the RIM paper, "Shared student architecture",
// and the decoder-bridging ablation of the supplementary material): the DINOv2-B patch tokens —
// the same tensor that feeds SALAD — plus a frozen VGG19-BN detail stream go into a DeDoDe-style
// multiscale descriptor decoder that outputs a 256-channel dense map D_S(I).
//
// Three ways to bridge the 768-d ViT-B tokens to the decoder (Table "decoder bridging"):
//   kNative768   the decoder's top stage ("14") takes 768 channels and is trained from scratch;
//                the paper's choice. The default stage list is DeDoDe-G's with the top refiner at
//                hidden width 512 (768 -> 512 -> 512 + 256), which gives the paper's ~5.6 M
//                decoder parameters (5,625,249); the G layout at 768 input would be 8.02 M.
//   kMlpAdapter  token-wise Linear(768, 1024) + GELU + Linear(1024, 1024) in front of the
//                pretrained DeDoDe-G decoder (1024-d top input).
//   kConvAdapter a 1x1 Conv2d(768, 1024) in front of the pretrained DeDoDe-G decoder.
// The stage list is configurable, so other layouts can be built and counted.
//
// Parameter names: encoder.vgg.layers.N.* and decoder.layers.<scale>.* exactly as in
// dedode_descriptor_G.pth (so the adapters load the pretrained G decoder and the VGG stream by
// name), plus adapter.* for the bridges.
#pragma once

#include <torch/nn/module.h>
#include <torch/nn/modules/container/sequential.h>
#include <torch/nn/pimpl.h>

#include <string>
#include <vector>

#include "infer/nets/dedode.h"

namespace rim::nets {

enum class StudentBridge { kNative768, kMlpAdapter, kConvAdapter };
// "native768", "mlp", "conv".
StudentBridge ParseStudentBridge(const std::string& name);
std::string StudentBridgeName(StudentBridge bridge);

struct RimStudentOptions {
  int64_t token_dim = 768;  // ViT width of the shared tokens (DINOv2-B)
  StudentBridge bridge = StudentBridge::kNative768;
  int64_t adapter_dim = 1024;     // decoder top input behind an adapter (DeDoDe-G: 1024)
  int64_t adapter_hidden = 1024;  // hidden width of the MLP adapter
  int vgg_depth = 19;             // the VGG-BN detail stream
  int64_t descriptor_dim = 256;   // dense descriptor channels
  // Decoder stages, coarse to fine, the first being "14" (the token grid); empty: the default of
  // the bridge (RimStudentNativeStages for kNative768, DedodeDescriptorGStages for adapters).
  std::vector<DecoderStage> stages;
  void Check() const;
};

// The paper's native-768 decoder: DeDoDe-G's list with the top refiner (token_dim, 512, 768).
std::vector<DecoderStage> RimStudentNativeStages(int64_t token_dim = 768, int64_t top_hidden = 512);

class RimStudentImpl : public torch::nn::Module {
 public:
  explicit RimStudentImpl(const RimStudentOptions& options = {});

  // Dense descriptors (B, 256, H, W) from the image (for the VGG stream) and the shared ViT patch
  // tokens, either (B, N, C) with N = (H/14)(W/14) row-major or already (B, C, H/14, W/14).
  at::Tensor forward(const at::Tensor& image, const at::Tensor& tokens);
  // Same, from precomputed VGG maps (finest first).
  at::Tensor Decode(const std::vector<at::Tensor>& vgg_features, const at::Tensor& token_map);
  // (B, N, C) tokens -> (B, C, h, w) for an H x W image; passes (B, C, h, w) through.
  static at::Tensor TokenMap(const at::Tensor& tokens, int64_t height, int64_t width);

  VggFeatures vgg() const { return encoder_->vgg; }
  Decoder decoder() const { return decoder_; }
  const RimStudentOptions& options() const { return options_; }
  // Trainable parameter counts: the decoder, the adapter (0 for native-768), the VGG stream.
  int64_t DecoderParameters() const;
  int64_t AdapterParameters() const;

 private:
  RimStudentOptions options_;
  VggDinov2Encoder encoder_{nullptr};  // encoder.vgg.*
  torch::nn::Sequential adapter_{nullptr};
  Decoder decoder_{nullptr};
};
TORCH_MODULE(RimStudent);

// Number of parameter elements of a module (buffers excluded), as PyTorch's
// sum(p.numel() for p in m.parameters()).
int64_t CountParameters(const torch::nn::Module& module);

}  // namespace rim::nets
