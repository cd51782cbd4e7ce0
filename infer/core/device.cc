#include "infer/core/device.h"

#include <dlfcn.h>
#include <link.h>
#include <torch/torch.h>
#include <torch/version.h>

#include <cstring>
#include <string>

#include "data/core/check.h"

namespace rim {

c10::Device ParseDevice(const std::string& spec) {
  c10::Device device(c10::kCPU);
  try {
    device = c10::Device(spec);
  } catch (const std::exception&) {
    RIM_FAIL() << "unknown device '" << spec << "' (expected cpu, cuda or cuda:N)";
  }
  RIM_CHECK(device.is_cpu() || device.is_cuda())
      << "unsupported device '" << spec << "' (expected cpu, cuda or cuda:N)";
  if (device.is_cuda()) {
    RIM_CHECK(torch::cuda::is_available())
        << "--device " << spec
        << " asked for CUDA but this LibTorch build has no usable CUDA device";
    RIM_CHECK(!device.has_index() || device.index() < int(torch::cuda::device_count()))
        << "--device " << spec << ": only " << torch::cuda::device_count() << " CUDA device(s)";
  }
  return device;
}

void SetNumThreads(int threads) {
  if (threads > 0) torch::set_num_threads(threads);
}

namespace {
int FindBlas(struct dl_phdr_info* info, size_t, void* data) {
  const char* name = info->dlpi_name;
  if (name && (std::strstr(name, "libblas") || std::strstr(name, "openblas") ||
               std::strstr(name, "libmkl") || std::strstr(name, "blis"))) {
    auto* out = static_cast<std::string*>(data);
    if (out->empty()) *out = name;
  }
  return 0;
}

std::string LoadedBlasLibrary() {
  std::string name;
  dl_iterate_phdr(FindBlas, &name);
  if (name.empty()) return "unknown";
  char resolved[4096];
  if (realpath(name.c_str(), resolved)) return resolved;
  return name;
}

std::string LoadedAllocator() { return dlsym(RTLD_DEFAULT, "tc_malloc") ? "tcmalloc" : "glibc"; }

}  // namespace

std::string RuntimeSummary() {
  std::string s = "LibTorch " TORCH_VERSION;
  s += ", CUDA " + std::string(torch::cuda::is_available() ? "available" : "not available");
  s += ", threads " + std::to_string(torch::get_num_threads());
  s += ", BLAS " + LoadedBlasLibrary();
  s += ", allocator " + LoadedAllocator();
  return s;
}

}  // namespace rim
