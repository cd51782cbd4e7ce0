// Loading weights by name: a module's state dict (parameters and buffers, in the order PyTorch's
// Module.state_dict() lists them) and a strict, by-name copy of a checkpoint into a module.
//
//   weights::LoadStateDict(*model, weights::ExtractStateDict(file.tensors),
//                          {.strip_prefix = "backbone.model."});
//
// A missing, unexpected or wrongly shaped key fails with the names and shapes involved; nothing
// is copied unless everything matches (never a silent partial load).
#pragma once

#include <torch/nn/module.h>

#include <string>
#include <vector>

#include "infer/weights/tensor_map.h"

namespace rim::weights {

// Parameters and buffers by dotted name: for each module its own parameters, then its own
// buffers, then its children in registration order (= torch.nn.Module.state_dict() order).
// Undefined (null) parameters and buffers are skipped. The tensors alias the module's.
TensorMap StateDict(const torch::nn::Module& module);

struct LoadOptions {
  // Only checkpoint keys starting with strip_prefix take part, with the prefix removed (others
  // are ignored, e.g. "aggregator.*" when loading "backbone.model." into the backbone alone).
  std::string strip_prefix;
  // Then prepended to every remaining checkpoint key (loading a bare ViT into a wrapper).
  std::string add_prefix;
  // false: missing and unexpected keys are tolerated (and reported); wrong shapes still fail.
  bool strict = true;
};

struct LoadReport {
  std::vector<std::string> loaded;      // module keys that received a tensor
  std::vector<std::string> missing;     // module keys the checkpoint lacks (strict: empty)
  std::vector<std::string> unexpected;  // checkpoint keys the module lacks (strict: empty)
};

// Copies each checkpoint tensor into the module's tensor of the same name under NoGrad, casting
// to the destination's dtype (float16/bfloat16 weights into float32 parameters) and moving it to
// the destination's device. Floating-point values never go into integer tensors or back. Throws
// rim::Error listing every missing, unexpected (strict) and wrongly shaped key with its shape.
LoadReport LoadStateDict(torch::nn::Module& module, const TensorMap& checkpoint,
                         const LoadOptions& options = {});

// The model's weights inside a training checkpoint: the "state_dict." level of a Lightning file,
// "model_state_dict." or "model." when the file also holds optimizer state, "module." when every
// key carries it (DataParallel); otherwise the map unchanged.
TensorMap ExtractStateDict(const TensorMap& checkpoint);

}  // namespace rim::weights
