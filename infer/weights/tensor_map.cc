#include "infer/weights/tensor_map.h"

#include "data/core/check.h"

namespace rim::weights {

void TensorMap::Set(const std::string& name, const at::Tensor& tensor) {
  auto it = index_.find(name);
  if (it != index_.end()) {
    items_[it->second].second = tensor;
    return;
  }
  index_.emplace(name, items_.size());
  items_.emplace_back(name, tensor);
}

const at::Tensor* TensorMap::Find(const std::string& name) const {
  auto it = index_.find(name);
  return it == index_.end() ? nullptr : &items_[it->second].second;
}

const at::Tensor& TensorMap::At(const std::string& name) const {
  const at::Tensor* t = Find(name);
  RIM_CHECK(t != nullptr) << "no tensor named '" << name << "' (" << items_.size() << " tensors)";
  return *t;
}

bool TensorMap::Erase(const std::string& name) {
  auto it = index_.find(name);
  if (it == index_.end()) return false;
  items_.erase(items_.begin() + static_cast<std::ptrdiff_t>(it->second));
  index_.clear();
  for (size_t i = 0; i < items_.size(); ++i) index_.emplace(items_[i].first, i);
  return true;
}

std::vector<std::string> TensorMap::Names() const {
  std::vector<std::string> names;
  names.reserve(items_.size());
  for (const auto& kv : items_) names.push_back(kv.first);
  return names;
}

int64_t TensorMap::NumElements() const {
  int64_t n = 0;
  for (const auto& kv : items_) n += kv.second.numel();
  return n;
}

TensorMap TensorMap::WithPrefixStripped(const std::string& prefix) const {
  TensorMap out;
  for (const auto& [name, t] : items_) {
    if (name.compare(0, prefix.size(), prefix) == 0) out.Set(name.substr(prefix.size()), t);
  }
  return out;
}

TensorMap TensorMap::WithPrefixAdded(const std::string& prefix) const {
  TensorMap out;
  for (const auto& [name, t] : items_) out.Set(prefix + name, t);
  return out;
}

}  // namespace rim::weights
