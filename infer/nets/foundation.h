// The shipped foundation weights (weights/foundation, made by scripts/foundation) and their
// fingerprint: what the models compute on a fixed procedural image, recorded when the weights are
// made (`rim fingerprint --record`) and checked by the tests and `rim fingerprint`.
//   retriever.safetensors           VprModel (tiny ViT + SALAD): global descriptor
//   teacher_descriptor.safetensors  DeDoDe-G-style descriptor with its ViT: dense map (subsampled)
//   teacher_detector.safetensors    DeDoDe detector: top-64 keypoints and their scores
#pragma once

#include <ATen/core/Tensor.h>

#include <string>

#include "infer/weights/tensor_map.h"

namespace rim::nets {

// The fixed input: a deterministic procedural RGB image (3, size, size) in [0, 1] (sums of
// oriented sinusoids and a checker of blocks; no file, no RNG), ImageNet-normalised.
at::Tensor FingerprintImage(int64_t size = 112);

// "global" (D), "dense" (256, h, w) the descriptor map every 4th pixel, "keypoints" (64, 2),
// "scores" (64) of the three files in `dir`.
weights::TensorMap ComputeFingerprint(const std::string& dir, int64_t size = 112);

struct FingerprintCheck {
  bool ok = true;
  std::string message;  // what differs, or a summary when ok
};
// Compares the models of `dir` with `dir`/fingerprint.safetensors (global cosine > 0.9999,
// dense and keypoints within tolerance) and each file's config metadata with the model built
// from it. The fingerprint's tolerance allows float32 rounding across machines, not changes.
FingerprintCheck CheckFingerprint(const std::string& dir);

}  // namespace rim::nets
