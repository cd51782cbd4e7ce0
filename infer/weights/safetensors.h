// safetensors: read and write (https://github.com/huggingface/safetensors format).
//
// Layout: 8-byte little-endian header length N, N bytes of UTF-8 JSON mapping each tensor name to
// {"dtype", "shape", "data_offsets": [begin, end]} (offsets relative to the end of the header),
// plus an optional "__metadata__" object of string -> string; then the raw little-endian,
// C-contiguous data. Our own checkpoints keep their model config (JSON) in the metadata.
//
// The reader validates everything against the file size before allocating: unknown dtypes,
// offsets out of range or overlapping, shapes whose byte size disagrees with the offsets,
// malformed JSON or a header larger than the file all raise rim::Error naming the file.
#pragma once

#include <functional>
#include <map>
#include <string>
#include <string_view>

#include "infer/weights/tensor_map.h"

namespace rim::weights {

struct SafetensorsFile {
  TensorMap tensors;                            // in header order of data offsets
  std::map<std::string, std::string> metadata;  // "__metadata__"
};

// Reads a whole file. `what` names it in errors (defaults to the path).
SafetensorsFile ReadSafetensors(const std::string& path);
// Parses an in-memory image of a file (used by the reader and the fuzzer).
SafetensorsFile ParseSafetensors(const std::string& bytes, const std::string& what);
// The parser behind both, over bytes that stay valid during the call; `copied(range)` is called
// with each tensor's bytes once copied (ReadSafetensors maps the file and drops those pages).
SafetensorsFile ParseSafetensorsView(std::string_view bytes, const std::string& what,
                                     const std::function<void(std::string_view)>& copied = {});

// Writes tensors (any device, any strides: copied to contiguous CPU) atomically.
void WriteSafetensors(const std::string& path, const TensorMap& tensors,
                      const std::map<std::string, std::string>& metadata = {});
std::string SerializeSafetensors(const TensorMap& tensors,
                                 const std::map<std::string, std::string>& metadata = {});

}  // namespace rim::weights
