// Run-time device and thread selection, and facts about the numeric libraries in use.
// Nothing in the project assumes CPU: every command takes `--device cpu|cuda[:N]` and passes the
// resulting torch::Device down.
#pragma once

#include <c10/core/Device.h>

#include <string>

namespace rim {

// Parses "cpu", "cuda", "cuda:1". Throws rim::Error when CUDA is asked for but this LibTorch
// build has none, or no device is visible.
c10::Device ParseDevice(const std::string& spec);

// Sets intra-op threads (<= 0 keeps LibTorch's default).
void SetNumThreads(int threads);

// One line: LibTorch version, CUDA availability, threads, BLAS, allocator.
std::string RuntimeSummary();

}  // namespace rim
