// An ordered name -> tensor map: what every checkpoint reader returns and every writer takes.
// Order is the file's order (state_dict order for PyTorch files), names are unique.
#pragma once

#include <ATen/core/Tensor.h>

#include <string>
#include <unordered_map>
#include <utility>
#include <vector>

namespace rim::weights {

class TensorMap {
 public:
  // Inserts or replaces; a new name goes to the end.
  void Set(const std::string& name, const at::Tensor& tensor);
  bool Contains(const std::string& name) const { return index_.count(name) > 0; }
  // Throws rim::Error naming the key (and the map's size) when absent.
  const at::Tensor& At(const std::string& name) const;
  const at::Tensor* Find(const std::string& name) const;
  // Removes `name`; returns false when absent.
  bool Erase(const std::string& name);

  size_t size() const { return items_.size(); }
  bool empty() const { return items_.empty(); }
  const std::vector<std::pair<std::string, at::Tensor>>& items() const { return items_; }
  std::vector<std::string> Names() const;
  // Total number of elements over all tensors.
  int64_t NumElements() const;

  // Keys starting with `prefix`, with the prefix removed (order kept).
  TensorMap WithPrefixStripped(const std::string& prefix) const;
  // Every key with `prefix` prepended.
  TensorMap WithPrefixAdded(const std::string& prefix) const;

 private:
  std::vector<std::pair<std::string, at::Tensor>> items_;
  std::unordered_map<std::string, size_t> index_;
};

}  // namespace rim::weights
