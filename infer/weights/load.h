// One entry point for every tensor file we read: .safetensors, and PyTorch .pth/.pt/.ckpt/.bin
// (told apart by content, not only by extension).
#pragma once

#include <map>
#include <string>

#include "infer/weights/tensor_map.h"

namespace rim::weights {

struct TensorFile {
  TensorMap tensors;
  std::map<std::string, std::string> metadata;  // safetensors __metadata__ (empty for .pth)
  std::string format;                           // "safetensors" or "pytorch"
};

TensorFile ReadTensorFile(const std::string& path);

}  // namespace rim::weights
