// What a checkpoint holds: parameter counts per top-level module and which known model its keys
// and shapes match (the rules behind `rim info`). Pure functions of the tensor map: no file of
// the reference fixtures is consulted at run time.
//
// Known models (at any key prefix, e.g. "backbone.model." or "state_dict."):
//   - DINOv2 ViT-S/14, B/14, L/14, g/14 (width 384/768/1024/1536, 12/12/24/40 blocks; SwiGLU for
//     g, register tokens when present), and DINOv2-style ViTs of other sizes;
//   - SALAD: the aggregator (token_features, cluster_features, score, dust_bin) alone, and the
//     full VPR model (backbone.model.* + aggregator.*), "dino_salad" at the paper configuration
//     (ViT-B/14, 64 clusters of 128 dims, 256-d token: 8448-d descriptor; RIM paper Sec. 3.3);
//   - DeDoDe detector (L/B by hidden blocks) and descriptor (B with a VGG19-BN encoder, G with
//     VGG19-BN + DINOv2), and the DeDoDe VGG encoder alone (layers.*);
//   - torchvision VGG11/13/16/19 with or without batch norm (features.* [+ classifier.*]).
#pragma once

#include <cstdint>
#include <string>
#include <utility>
#include <vector>

#include "infer/weights/tensor_map.h"

namespace rim::weights {

struct ModuleCount {
  std::string name;     // first key component
  int64_t tensors = 0;  // parameters and buffers
  int64_t elements = 0;
};

// Element counts grouped by the first key component, in order of first appearance.
std::vector<ModuleCount> CountByTopLevelModule(const TensorMap& tensors);

// One line per recognised model, e.g. "DINOv2 ViT-B/14 (12 blocks, width 768) at
// 'backbone.model.'". Empty when nothing matches. A composite model is reported once (SALAD, not
// also its ViT).
std::vector<std::string> IdentifyModels(const TensorMap& tensors);

}  // namespace rim::weights
