// Placeholder until the zip + restricted-unpickler reader lands (issue 2, checkpoint I/O).
#include "infer/weights/pytorch_checkpoint.h"

#include "data/core/check.h"

namespace rim::weights {

TensorMap ParseTorchCheckpoint(const std::string&, const std::string& what) {
  RIM_FAIL() << what << ": PyTorch checkpoint reader not built yet";
}

TensorMap ReadTorchCheckpoint(const std::string& path) { return ParseTorchCheckpoint("", path); }

}  // namespace rim::weights
