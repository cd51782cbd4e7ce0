// Loading DeDoDe parts from files, for every consumer of a trained teacher (the distillation
// trainer, the "separate" localization backend, the matching benchmark):
//   descriptor  the official dedode_descriptor_{B,G}.pth (options from the tensor shapes) or our
//               descriptor.safetensors of `rim train teacher` (metadata "config": the descriptor
//               options, or {"descriptor": ..., "dinov2": ...}; the ViT's weights may travel in
//               the file as "dinov2.*")
//   detector    the official dedode_detector_L.pth or our detector.safetensors (metadata "config":
//               the detector options, or a RimModel file's {"detector": ...}); else the options
//               are inferred from the shapes
// Every failure names the file.
#pragma once

#include <optional>
#include <string>

#include "infer/nets/dedode.h"
#include "infer/nets/dinov2.h"

namespace rim::nets {

struct DescriptorWithVit {
  DedodeDescriptor descriptor{nullptr};
  // The descriptor's DINOv2 (G only): from the file's "dinov2.*" tensors, else from
  // `dinov2_path`; null when the descriptor is G but neither holds one (the caller decides).
  DinoVisionTransformer vit{nullptr};
};

// The descriptor (strict by-name load) and, for G, its ViT (not attached). Eval mode, CPU.
DescriptorWithVit LoadDedodeDescriptorFile(const std::string& path,
                                           const std::string& dinov2_path = "");

// The detector (strict by-name load). Eval mode, CPU.
DedodeDetector LoadDedodeDetectorFile(const std::string& path);

}  // namespace rim::nets
