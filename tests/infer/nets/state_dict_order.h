// Test helper: a module's state_dict entries in PyTorch's order (per module, pre-order: its own
// parameters, then its own buffers, then its children), for comparisons with the manifests.
#pragma once

#include <torch/torch.h>

#include <fstream>
#include <nlohmann/json.hpp>
#include <string>
#include <utility>
#include <vector>

namespace rim::test {

struct StateEntry {
  std::string key;
  std::vector<int64_t> shape;
  bool parameter;
};

inline void CollectStateDict(const torch::nn::Module& m, const std::string& prefix,
                             std::vector<StateEntry>* out) {
  for (const auto& p : m.named_parameters(/*recurse=*/false)) {
    out->push_back({prefix + p.key(), p.value().sizes().vec(), true});
  }
  for (const auto& b : m.named_buffers(/*recurse=*/false)) {
    out->push_back({prefix + b.key(), b.value().sizes().vec(), false});
  }
  for (const auto& c : m.named_children())
    CollectStateDict(*c.value(), prefix + c.key() + ".", out);
}

inline std::vector<StateEntry> StateDictOrder(const torch::nn::Module& m) {
  std::vector<StateEntry> out;
  CollectStateDict(m, "", &out);
  return out;
}

inline nlohmann::json ReadJson(const std::string& path) {
  std::ifstream in(path);
  return nlohmann::json::parse(in);
}

}  // namespace rim::test
