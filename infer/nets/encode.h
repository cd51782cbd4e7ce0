// Global descriptors for a folder of images with the SALAD retriever (`rim encode`).
#pragma once

#include <string>
#include <vector>

#include "infer/core/precision.h"
#include "infer/nets/vpr_model.h"

namespace rim::nets {

struct EncodeOptions {
  std::string weights;  // dino_salad.ckpt / our safetensors; empty: random init (--model)
  std::string model;    // preset ("paper", "tiny", "vitb14", ...); empty: from the weights
  std::string images;   // folder of images
  std::string out;      // output .safetensors
  int height = 322;     // network input size (multiple of 14)
  int width = 322;
  int batch = 8;           // images per forward pass
  bool recursive = false;  // also images in sub-folders
  uint64_t seed = 0;       // random init seed (no weights)
  c10::Device device = c10::kCPU;
  Precision precision = Precision::kFloat32;  // autocast; descriptors are stored as float32
  bool progress = true;

  void Check() const;
};

struct EncodeResult {
  std::vector<std::string> names;  // image paths relative to the folder, sorted
  at::Tensor descriptors;          // (N, dim) float32 on the CPU
  VprModelConfig config;
};

// Builds the model as the options say: from a checkpoint (config from its metadata when it is
// one of ours, else inferred from the tensor shapes, or the --model preset), or randomly
// initialised from a preset when no weights are given. Returns it in eval mode on `device`.
VprModel BuildVprModel(const std::string& weights, const std::string& model, uint64_t seed);

// Encodes every image of the folder; throws rim::Error naming the first unreadable image.
EncodeResult EncodeFolder(const EncodeOptions& options);

// Writes descriptors ("descriptors") with the names and the model config in the metadata.
void WriteDescriptors(const std::string& path, const EncodeResult& result,
                      const EncodeOptions& options);

}  // namespace rim::nets
