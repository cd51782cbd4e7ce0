// `rim match`: local features of two images with a chosen detector/descriptor, matched, written as
// CSV + JSON (pixel coordinates of the original images) and a side-by-side PNG with the matches.
//
// Local features (--local):
//   dedode-b  DeDoDe detector (L) + descriptor B (--weights dedode_descriptor_B.pth)
//   dedode-g  DeDoDe detector (L) + descriptor G (--weights dedode_descriptor_G.pth, --dinov2
//             dinov2_vitl14_pretrain.pth): the distillation teacher
//   rim       the RIM model's own detector and distilled student descriptors on the shared
//             DINOv2-B tokens (--weights: a RimModel safetensors, rim export --save-model)
// Parts without weights are randomly initialised from --preset (smoke runs only).
//
// Pixel coordinates follow OpenCV (pixel i's centre at i), in each ORIGINAL image's frame, from
// nets::NormalizedToPixel (infer/nets/keypoints.h).
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/core/Device.h>

#include <string>

#include "infer/match/matchers.h"

namespace rim::match {

struct PairMatchOptions {
  std::string image_a, image_b;   // image files (any format OpenCV reads)
  std::string out;                // output folder (created)
  std::string local = "rim";      // dedode-b | dedode-g | rim
  std::string weights;            // descriptor (dedode-b/g) or RimModel (rim) weights
  std::string detector;           // DeDoDe detector weights for dedode-b/g (dedode_detector_L.pth)
  std::string dinov2;             // DINOv2 weights of descriptor G (dinov2_vitl14_pretrain.pth)
  std::string preset = "paper";   // shapes of parts without weights: paper | tiny
  uint64_t seed = 0;              // seed of random weights
  int height = 518, width = 518;  // network input size (multiple of 14; 8 suffices for dedode-b)
  int64_t num_keypoints = 2000;   // keypoints per image
  std::string matcher = "dual-softmax";  // dual-softmax | mnn
  DualSoftmaxOptions dual_softmax;       // DeDoDe's demo defaults (normalise, 20, 0.01)
  int max_draw = 1000;  // matches drawn in the picture (highest scores first); 0: all
  c10::Device device = c10::kCPU;
  void Check() const;
};

struct PairMatchResult {
  at::Tensor keypoints_a, keypoints_b;  // (N, 2) float32 OpenCV pixels of the original images
  at::Tensor scores_a, scores_b;        // (N,) detector confidences
  at::Tensor pairs;                     // (K, 2) int64 (index in a, index in b)
  at::Tensor match_scores;              // (K,) float32 (dual-softmax P or MNN similarity)
  int width_a = 0, height_a = 0, width_b = 0, height_b = 0;  // original image sizes
};

// Reads both images, extracts and matches. Throws rim::Error naming an unreadable image.
PairMatchResult MatchImagePair(const PairMatchOptions& options);

// Writes out/matches.csv (index,xa,ya,xb,yb,score), out/matches.json (options, sizes, counts,
// the same rows) and out/matches.png (a | b side by side, one line per drawn match). Atomic.
void WritePairMatches(const PairMatchOptions& options, const PairMatchResult& result);

}  // namespace rim::match
