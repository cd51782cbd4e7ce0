#include "infer/weights/load.h"

#include <fstream>

#include "data/core/check.h"
#include "data/core/strings.h"
#include "data/core/fs.h"
#include "infer/weights/mapped_file.h"
#include "infer/weights/pytorch_checkpoint.h"
#include "infer/weights/safetensors.h"

namespace rim::weights {

TensorFile ReadTensorFile(const std::string& path) {
  MappedFile file(path);
  const std::string_view bytes = file.bytes();
  auto release = [&file](std::string_view range) { file.Release(range); };
  TensorFile out;
  // Zip archives (torch.save since 1.6) start with "PK\x03\x04"; a bare pickle (0x80) is the
  // legacy torch.save format, which the PyTorch reader names in its error.
  if (StartsWith(bytes, "PK\x03\x04") || (!bytes.empty() && uint8_t(bytes[0]) == 0x80)) {
    out.tensors = ParseTorchCheckpointView(bytes, path, release);
    out.format = "pytorch";
    return out;
  }
  RIM_CHECK(bytes.size() >= 9 && bytes[8] == '{')
      << path << ": neither a PyTorch zip checkpoint nor a safetensors file";
  SafetensorsFile st = ParseSafetensorsView(bytes, path, release);
  out.tensors = std::move(st.tensors);
  out.metadata = std::move(st.metadata);
  out.format = "safetensors";
  return out;
}

}  // namespace rim::weights
