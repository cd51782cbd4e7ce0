#include "infer/core/precision.h"

#include <ATen/autocast_mode.h>

#include "data/core/check.h"
#include "data/core/choices.h"
#include "infer/core/cli.h"  // PrecisionChoices: the one list of names

namespace rim {

const std::vector<std::pair<std::string, Precision>>& PrecisionChoices() {
  static const std::vector<std::pair<std::string, Precision>> choices = {
      {"fp32", Precision::kFloat32}, {"bf16", Precision::kBFloat16}};
  return choices;
}

Precision ParsePrecision(const std::string& name) {
  return ChoiceValue(PrecisionChoices(), name, "the precision");
}

std::string PrecisionName(Precision p) {
  return ChoiceName(PrecisionChoices(), p, "the precision");
}

AutocastGuard::AutocastGuard(Precision precision, const c10::Device& device) {
  if (precision == Precision::kFloat32) return;
  active_ = true;
  cuda_ = device.is_cuda();
  RIM_CHECK(cuda_ || device.is_cpu())
      << "bf16 autocast supports cpu and cuda, got " << device.str();
  if (cuda_) {
    was_enabled_ = at::autocast::is_enabled();
    was_dtype_ = at::autocast::get_autocast_gpu_dtype();
    at::autocast::set_autocast_gpu_dtype(at::kBFloat16);
    at::autocast::set_enabled(true);
  } else {
    was_enabled_ = at::autocast::is_cpu_enabled();
    was_dtype_ = at::autocast::get_autocast_cpu_dtype();
    at::autocast::set_autocast_cpu_dtype(at::kBFloat16);
    at::autocast::set_cpu_enabled(true);
  }
  at::autocast::increment_nesting();
}

AutocastGuard::~AutocastGuard() {
  if (!active_) return;
  if (cuda_) {
    at::autocast::set_enabled(was_enabled_);
    at::autocast::set_autocast_gpu_dtype(was_dtype_);
  } else {
    at::autocast::set_cpu_enabled(was_enabled_);
    at::autocast::set_autocast_cpu_dtype(was_dtype_);
  }
  if (at::autocast::decrement_nesting() == 0) at::autocast::clear_cache();
}

AutocastCacheScope::AutocastCacheScope(Precision precision)
    : active_(precision != Precision::kFloat32), thread_(std::this_thread::get_id()) {
  if (active_) at::autocast::increment_nesting();
}

AutocastCacheScope::~AutocastCacheScope() {
  if (!active_ || std::this_thread::get_id() != thread_) return;
  if (at::autocast::decrement_nesting() == 0) at::autocast::clear_cache();
}

}  // namespace rim
