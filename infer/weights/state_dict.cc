#include "infer/weights/state_dict.h"

#include <torch/torch.h>

#include <sstream>
#include <unordered_set>

#include "data/core/check.h"
#include "data/core/strings.h"

namespace rim::weights {
namespace {

void Collect(const torch::nn::Module& module, const std::string& prefix, TensorMap& out) {
  for (const auto& p : module.named_parameters(/*recurse=*/false)) {
    if (p.value().defined()) out.Set(prefix + p.key(), p.value());
  }
  for (const auto& b : module.named_buffers(/*recurse=*/false)) {
    if (b.value().defined()) out.Set(prefix + b.key(), b.value());
  }
  for (const auto& c : module.named_children()) Collect(*c.value(), prefix + c.key() + ".", out);
}

std::string Shape(const at::Tensor& t) {
  std::ostringstream s;
  s << t.sizes() << " " << c10::toString(t.scalar_type());
  return s.str();
}

void ListSome(std::ostringstream& msg, const char* title, const std::vector<std::string>& lines) {
  if (lines.empty()) return;
  constexpr size_t kMax = 40;
  msg << "\n  " << title << " (" << lines.size() << "):";
  for (size_t i = 0; i < lines.size() && i < kMax; ++i) msg << "\n    " << lines[i];
  if (lines.size() > kMax) msg << "\n    ... and " << (lines.size() - kMax) << " more";
}

}  // namespace

TensorMap StateDict(const torch::nn::Module& module) {
  TensorMap out;
  Collect(module, "", out);
  return out;
}

LoadReport LoadStateDict(torch::nn::Module& module, const TensorMap& checkpoint,
                         const LoadOptions& options) {
  TensorMap source = checkpoint;
  if (!options.strip_prefix.empty()) source = source.WithPrefixStripped(options.strip_prefix);
  if (!options.add_prefix.empty()) source = source.WithPrefixAdded(options.add_prefix);
  const TensorMap target = StateDict(module);
  RIM_CHECK(options.strip_prefix.empty() || !source.empty() || checkpoint.empty() || target.empty())
      << "no checkpoint key starts with '" << options.strip_prefix << "' (the first key is '"
      << checkpoint.items().front().first << "')";

  LoadReport report;
  std::vector<std::string> missing, unexpected, wrong;
  for (const auto& [name, dst] : target.items()) {
    const at::Tensor* src = source.Find(name);
    if (!src) {
      report.missing.push_back(name);
      missing.push_back(name + " " + Shape(dst));
      continue;
    }
    if (src->sizes() != dst.sizes()) {
      wrong.push_back(name + ": checkpoint " + Shape(*src) + ", module " + Shape(dst));
    } else if (at::isFloatingType(src->scalar_type()) != at::isFloatingType(dst.scalar_type()) ||
               at::isComplexType(src->scalar_type()) != at::isComplexType(dst.scalar_type())) {
      wrong.push_back(name + ": checkpoint dtype " + c10::toString(src->scalar_type()) +
                      " cannot go into " + c10::toString(dst.scalar_type()));
    }
  }
  // NaN / Inf weights gave 100 % NaN descriptors with exit 0 (issue 17): refused, naming them.
  std::vector<std::string> non_finite;
  for (const auto& [name, dst] : target.items()) {
    const at::Tensor* src = source.Find(name);
    if (!src || !src->defined() || !at::isFloatingType(src->scalar_type()) || src->numel() == 0)
      continue;
    if (at::isfinite(*src).all().item<bool>()) continue;
    const int64_t bad = (~at::isfinite(*src)).sum().item<int64_t>();
    non_finite.push_back(name + " (" + std::to_string(bad) + " of " + std::to_string(src->numel()) +
                         " values)");
  }
  for (const auto& [name, src] : source.items()) {
    if (!target.Contains(name)) {
      report.unexpected.push_back(name);
      unexpected.push_back(name + " " + Shape(src));
    }
  }
  if (!non_finite.empty()) {
    std::ostringstream msg;
    msg << "checkpoint has non-finite weights (NaN or Inf)";
    ListSome(msg, "in", non_finite);
    RIM_FAIL() << msg.str();
  }
  const bool fail = !wrong.empty() || (options.strict && (!missing.empty() || !unexpected.empty()));
  if (fail) {
    std::ostringstream msg;
    msg << "checkpoint does not match the module (" << source.size() << " checkpoint keys";
    if (!options.strip_prefix.empty()) msg << " under '" << options.strip_prefix << "'";
    msg << ", " << target.size() << " module keys)";
    ListSome(msg, "wrong shape or dtype", wrong);
    if (options.strict) {
      ListSome(msg, "missing from the checkpoint", missing);
      ListSome(msg, "unexpected in the checkpoint", unexpected);
    }
    RIM_FAIL() << msg.str();
  }
  torch::NoGradGuard no_grad;
  for (const auto& [name, dst] : target.items()) {
    const at::Tensor* src = source.Find(name);
    if (!src) continue;
    at::Tensor d = dst;  // shares the module's storage
    d.copy_(*src);
    report.loaded.push_back(name);
  }
  return report;
}

TensorMap ExtractStateDict(const TensorMap& checkpoint) {
  bool has_state_dict = false, has_model_state = false, has_model = false, has_optimizer = false;
  bool all_module = !checkpoint.empty();
  for (const auto& [name, t] : checkpoint.items()) {
    has_state_dict |= StartsWith(name, "state_dict.");
    has_model_state |= StartsWith(name, "model_state_dict.");
    has_model |= StartsWith(name, "model.");
    has_optimizer |= StartsWith(name, "optimizer");
    all_module &= StartsWith(name, "module.");
  }
  if (has_state_dict) return checkpoint.WithPrefixStripped("state_dict.");
  if (has_model_state) return checkpoint.WithPrefixStripped("model_state_dict.");
  if (has_model && has_optimizer) return checkpoint.WithPrefixStripped("model.");
  if (all_module) return checkpoint.WithPrefixStripped("module.");
  return checkpoint;
}

}  // namespace rim::weights
