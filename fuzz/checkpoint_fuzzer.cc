// libFuzzer target over the two readers of untrusted tensor files: ParseTorchCheckpoint (zip +
// restricted unpickler) and ParseSafetensors. Any exception other than rim::Error, any crash or
// sanitizer report, and any tensor whose view reaches outside its storage is a finding.
//
//   cmake -S . -B build-fuzz -DCMAKE_CXX_COMPILER=clang++ -DCMAKE_C_COMPILER=clang \
//         -DRIM_BUILD_FUZZERS=ON -DRIM_BUILD_TESTS=OFF
//   cmake --build build-fuzz --target checkpoint_fuzzer
//   build-fuzz/fuzz/checkpoint_fuzzer -max_total_time=300 fuzz/corpus
#include <ATen/ATen.h>

#include <cstdint>
#include <cstdlib>
#include <string>

#include "data/core/check.h"
#include "infer/weights/pytorch_checkpoint.h"
#include "infer/weights/safetensors.h"

namespace {

// Every element a tensor can address lies inside its storage.
void CheckInsideStorage(const rim::weights::TensorMap& m) {
  for (const auto& [name, t] : m.items()) {
    if (t.numel() == 0) continue;
    int64_t last = t.storage_offset();
    for (int64_t d = 0; d < t.dim(); ++d) last += (t.size(d) - 1) * t.stride(d);
    if (uint64_t(last + 1) * t.element_size() > t.storage().nbytes()) __builtin_trap();
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string bytes(reinterpret_cast<const char*>(data), size);
  try {
    CheckInsideStorage(rim::weights::ParseTorchCheckpoint(bytes, "fuzz"));
  } catch (const rim::Error&) {
  }
  try {
    CheckInsideStorage(rim::weights::ParseSafetensors(bytes, "fuzz").tensors);
  } catch (const rim::Error&) {
  }
  return 0;
}
