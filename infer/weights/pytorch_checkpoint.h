// PyTorch checkpoints without Python: the zip format written by torch.save
// (<archive>/data.pkl + <archive>/data/<key> storages), read by a restricted unpickler.
//
// Accepts a plain state_dict (OrderedDict with _metadata), nested dicts (a Lightning checkpoint's
// "state_dict", "model", ...), float32/float16/bfloat16/float64/int64/... storages, views with
// storage offsets and strides, and storages shared between tensors. Only the pickle globals a
// state dict needs are accepted; any other global is refused with an error naming it, so loading a
// file never runs code. Every allocation is bounded by the file size; truncated or hostile input
// raises rim::Error, never crashes.
#pragma once

#include <functional>
#include <string>
#include <string_view>

#include "infer/weights/tensor_map.h"

namespace rim::weights {

// All tensors of the checkpoint, keyed by their path in the pickled object: nested dict keys are
// joined with '.', so a Lightning file yields "state_dict.backbone.model.cls_token".
TensorMap ReadTorchCheckpoint(const std::string& path);
// Same, from an in-memory image of the file (`what` names it in errors; used by the fuzzer).
TensorMap ParseTorchCheckpoint(const std::string& bytes, const std::string& what);
// The parser behind both, over bytes that stay valid during the call; `copied(range)` is called
// with each storage's bytes once they are in their tensor (ReadTorchCheckpoint maps the file and
// drops those pages, so a load peaks at about one copy of the weights).
TensorMap ParseTorchCheckpointView(std::string_view bytes, const std::string& what,
                                   const std::function<void(std::string_view)>& copied = {});

}  // namespace rim::weights
