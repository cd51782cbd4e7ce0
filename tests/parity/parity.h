// Parity harness: every case under $RIM_REFERENCE_DIR/cases (default ../shared/reference/cases) is
// discovered by listing the directory when the binary starts and becomes one gtest test
// `parity.<case>`; ctest lists the same root each time it runs (parity_cases.cmake), one entry
// per case (ctest -R parity). No case found, or a case whose component is not registered, fails.
// A component registers how to build its module from case.json and compute the outputs:
//
//   RIM_REGISTER_PARITY(dinov2_vit, [](const rim::parity::Case& c) { ...; return outputs; });
//
// The harness runs the function once per file listed in `weights_files` (the .pth and, where
// present, the .safetensors copy), compares every output named in case.json with
// |y - r| <= atol + rtol * |r| (per_output_atol when given; integer outputs exactly) and prints
// `parity <case> ok max_abs_err=<x>` or `parity <case> FAILED ...`. Autograd is left on (loss cases
// check gradients): inference components take their own torch::NoGradGuard.
#pragma once

#include <functional>
#include <map>
#include <nlohmann/json.hpp>
#include <string>

#include "infer/weights/tensor_map.h"

namespace rim::parity {

struct Case {
  std::string name;                                 // directory name
  std::string dir;                                  // absolute path of the case directory
  nlohmann::json spec;                              // case.json
  weights::TensorMap io;                            // io.safetensors (inputs and reference outputs)
  weights::TensorMap weights;                       // the weights file under test
  std::string weights_file;                         // its file name
  std::map<std::string, weights::TensorMap> extra;  // extra_weights: name -> tensors

  const nlohmann::json& config() const { return spec.at("config"); }
  const at::Tensor& Input(const std::string& key) const { return io.At(key); }
};

// Computes the case's outputs (names as in case.json "outputs"); may omit none.
using ComputeFn = std::function<weights::TensorMap(const Case&)>;

void Register(const std::string& component, ComputeFn fn);
const std::map<std::string, ComputeFn>& Registry();

struct Registrar {
  Registrar(const std::string& component, ComputeFn fn) { Register(component, std::move(fn)); }
};

}  // namespace rim::parity

#define RIM_PARITY_CONCAT2(a, b) a##b
#define RIM_PARITY_CONCAT(a, b) RIM_PARITY_CONCAT2(a, b)
#define RIM_REGISTER_PARITY(component, fn) \
  static ::rim::parity::Registrar RIM_PARITY_CONCAT(parity_registrar_, __LINE__)(#component, fn)
