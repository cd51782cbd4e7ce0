#include "train/common.h"

#include <ATen/CPUGeneratorImpl.h>
#include <torch/torch.h>

#include <mutex>
#include <nlohmann/json.hpp>

#include "infer/weights/state_dict.h"

namespace rim::train {

double Seconds(std::chrono::steady_clock::time_point since) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - since).count();
}

weights::TensorMap WithoutPrefix(const weights::TensorMap& m, const std::string& prefix) {
  weights::TensorMap out;
  for (const auto& [k, t] : m.items()) {
    if (!StartsWith(k, prefix)) out.Set(k, t);
  }
  return out;
}

void LoadPrefixed(torch::nn::Module& module, const weights::TensorMap& tensors,
                  const std::string& prefix) {
  weights::LoadOptions lo;
  lo.strip_prefix = prefix;
  weights::TensorMap part;
  for (const auto& [k, t] : tensors.items()) {
    if (StartsWith(k, prefix)) part.Set(k, t);
  }
  weights::LoadStateDict(module, part, lo);
}

std::string LastCheckpoint(const std::string& out_dir) {
  return out_dir.empty() ? "" : out_dir + "/last.safetensors";
}

JsonlLog::JsonlLog(const std::string& path) {
  if (!path.empty()) out_.open(path, std::ios::app);
}

void JsonlLog::Write(const nlohmann::json& j) {
  if (out_.is_open()) out_ << j.dump() << "\n" << std::flush;
}

at::Tensor CpuRngState() {
  auto gen = at::detail::getDefaultCPUGenerator();
  std::lock_guard<std::mutex> lock(gen.mutex());
  return gen.get_state();
}

void SetCpuRngState(const at::Tensor& state) {
  auto gen = at::detail::getDefaultCPUGenerator();
  std::lock_guard<std::mutex> lock(gen.mutex());
  gen.set_state(state);
}

nlohmann::json SaveAdamWState(const torch::optim::AdamW& opt, const NamedParameters& named,
                              weights::TensorMap& out) {
  nlohmann::json steps = nlohmann::json::object();
  for (const auto& [k, p] : named) {
    auto it = opt.state().find(c10::guts::to_string(p.unsafeGetTensorImpl()));
    if (it == opt.state().end()) continue;
    const auto& s = static_cast<const torch::optim::AdamWParamState&>(*it->second);
    out.Set("optim." + k + ".exp_avg", s.exp_avg());
    out.Set("optim." + k + ".exp_avg_sq", s.exp_avg_sq());
    steps[k] = s.step();
  }
  return steps;
}

void RestoreAdamWState(torch::optim::AdamW& opt, const NamedParameters& named,
                       const weights::TensorMap& in, const nlohmann::json& steps) {
  for (const auto& [k, p] : named) {
    if (!steps.contains(k)) continue;
    auto s = std::make_unique<torch::optim::AdamWParamState>();
    s->step(steps[k].get<int64_t>());
    s->exp_avg(in.At("optim." + k + ".exp_avg").to(p.device()).clone());
    s->exp_avg_sq(in.At("optim." + k + ".exp_avg_sq").to(p.device()).clone());
    opt.state()[c10::guts::to_string(p.unsafeGetTensorImpl())] = std::move(s);
  }
}

}  // namespace rim::train
