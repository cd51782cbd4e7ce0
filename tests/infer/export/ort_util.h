// ONNX Runtime from the tests: runs a graph through node + onnxruntime-node (scripts/onnx_run.js)
// on float32 inputs and reads the outputs back as tensors; fixed procedural test images.
#pragma once

#include <gtest/gtest.h>
#include <torch/torch.h>

#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <string>

#include "data/core/check.h"
#include "data/core/fs.h"
#include "tests/test_util.h"

namespace rim::test {

inline std::string Quote(const std::string& s) {
  std::string out = "'";
  for (char c : s) {
    if (c == '\'')
      out += "'\\''";
    else
      out += c;
  }
  return out + "'";
}

// stdout + stderr of a shell command and its exit status.
inline std::string Shell(const std::string& cmd, int* status) {
  std::string out;
  FILE* p = popen((cmd + " 2>&1").c_str(), "r");
  if (!p) {
    *status = -1;
    return "popen failed";
  }
  char buf[4096];
  size_t n;
  while ((n = fread(buf, 1, sizeof(buf), p)) > 0) out.append(buf, n);
  *status = pclose(p);
  return out;
}

inline std::string Runner() { return SourceDir() + "/scripts/onnx_run.js"; }

// "" when ONNX Runtime can run here, else why not.
inline const std::string& OrtUnavailable() {
  static const std::string why = [] {
    int status = 0;
    Shell("node --version", &status);
    if (status != 0) return std::string("node is not installed (scripts/setup installs nodejs)");
    const std::string probe = Shell("node " + Quote(Runner()) + " --probe", &status);
    if (status != 0) {
      return "onnxruntime-node is not installed (scripts/setup puts it in .ort/): " +
             probe.substr(0, probe.find('\n'));
    }
    return std::string();
  }();
  return why;
}

inline void WriteTensor(const std::string& path, const at::Tensor& t) {
  const at::Tensor c = t.contiguous();
  std::ofstream out(path, std::ios::binary);
  out.write(static_cast<const char*>(c.data_ptr()), c.numel() * c.element_size());
}

// Runs `model` in ONNX Runtime (1 thread) on float32 inputs; returns the outputs by name.
inline std::map<std::string, at::Tensor> RunOrt(const std::string& model,
                                                const std::map<std::string, at::Tensor>& inputs,
                                                const std::string& dir) {
  const std::string in = dir + "/ort_in", out = dir + "/ort_out";
  std::filesystem::remove_all(in);
  std::filesystem::remove_all(out);
  std::filesystem::create_directories(in);
  nlohmann::json specs = nlohmann::json::array();
  for (const auto& [name, t] : inputs) {
    WriteTensor(in + "/" + name + ".bin", t.to(torch::kFloat));
    specs.push_back(
        {{"name", name}, {"file", name + ".bin"}, {"dims", t.sizes().vec()}, {"type", "float32"}});
  }
  std::ofstream(in + "/inputs.json") << specs.dump();
  int status = 0;
  const std::string log = Shell(
      "node " + Quote(Runner()) + " " + Quote(model) + " " + Quote(in) + " " + Quote(out), &status);
  RIM_CHECK(status == 0) << "ONNX Runtime failed on " << model << ": " << log;
  std::ifstream f(out + "/outputs.json");
  const nlohmann::json report = nlohmann::json::parse(f);
  std::map<std::string, at::Tensor> result;
  for (const auto& o : report.at("outputs")) {
    const std::string type = o.at("type");
    const auto dtype = type == "int64" ? torch::kLong : torch::kFloat;
    RIM_CHECK(type == "int64" || type == "float32") << "unexpected ORT output type " << type;
    const std::string bytes = ReadFileToString(out + "/" + o.at("file").get<std::string>());
    const std::vector<int64_t> dims = o.at("dims").get<std::vector<int64_t>>();
    at::Tensor t = torch::empty(dims, dtype);
    RIM_CHECK(static_cast<size_t>(t.numel() * t.element_size()) == bytes.size())
        << "ORT output " << o.at("name") << " has " << bytes.size() << " bytes";
    std::memcpy(t.data_ptr(), bytes.data(), bytes.size());
    result[o.at("name").get<std::string>()] = t;
  }
  return result;
}

inline double MaxAbs(const at::Tensor& a, const at::Tensor& b) {
  return (a.to(torch::kFloat) - b.to(torch::kFloat)).abs().max().item<double>();
}

inline double MinCosine(const at::Tensor& a, const at::Tensor& b) {
  return torch::cosine_similarity(a.to(torch::kFloat), b.to(torch::kFloat), 1).min().item<double>();
}

// Smooth procedural RGB images in [0, 1] (fixed), ImageNet-normalised: (B, 3, H, W).
inline at::Tensor FixedImages(int64_t b, int64_t h, int64_t w) {
  at::Tensor y = torch::arange(h, torch::kFloat).view({1, 1, h, 1});
  at::Tensor x = torch::arange(w, torch::kFloat).view({1, 1, 1, w});
  std::vector<at::Tensor> images;
  for (int64_t i = 0; i < b; ++i) {
    std::vector<at::Tensor> ch;
    for (int c = 0; c < 3; ++c) {
      const double fx = 0.07 + 0.05 * c + 0.03 * i, fy = 0.11 - 0.02 * c + 0.04 * i;
      at::Tensor v = 0.5 + 0.3 * torch::sin(x * fx + y * fy + 1.3 * c + i) +
                     0.2 * torch::cos(x * fy * 0.7 - y * fx * 1.9 + 0.5 * i);
      ch.push_back(v.clamp(0, 1));
    }
    images.push_back(torch::cat(ch, 1));
  }
  at::Tensor rgb = torch::cat(images, 0).expand({b, 3, h, w}).contiguous();
  const at::Tensor mean = torch::tensor({0.485f, 0.456f, 0.406f}).view({1, 3, 1, 1});
  const at::Tensor std = torch::tensor({0.229f, 0.224f, 0.225f}).view({1, 3, 1, 1});
  return (rgb - mean) / std;
}

}  // namespace rim::test

#define SKIP_WITHOUT_ORT()                                                                \
  if (!::rim::test::OrtUnavailable().empty()) {                                           \
    GTEST_SKIP() << "ONNX Runtime comparison skipped: " << ::rim::test::OrtUnavailable(); \
  }
