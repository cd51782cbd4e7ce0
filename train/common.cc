#include "train/common.h"

#include <ATen/CPUGeneratorImpl.h>
#include <torch/torch.h>

#include <fstream>
#include <mutex>
#include <nlohmann/json.hpp>

#include "data/core/fs.h"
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

JsonlLog::JsonlLog(const std::string& path, int64_t resume_step) {
  if (path.empty()) return;
  std::ifstream in(path);
  if (in) {
    std::string kept, line;
    bool dropped = false;
    while (std::getline(in, line)) {
      nlohmann::json j = nlohmann::json::parse(line, nullptr, /*allow_exceptions=*/false);
      const bool after = j.is_object() && j.contains("step") && j["step"].is_number_integer() &&
                         j["step"].get<int64_t>() > resume_step;
      if (j.is_discarded() || !j.is_object() || after) {  // logged after the checkpoint, or cut
        dropped = true;
        continue;
      }
      Remember(j);
      kept += line + "\n";
    }
    in.close();
    if (dropped) WriteFileAtomic(path, kept);
  }
  out_.open(path, std::ios::app);
}

void JsonlLog::Remember(const nlohmann::json& j) {
  if (!j.contains("step") || !j["step"].is_number_integer()) return;
  const int64_t step = j["step"].get<int64_t>();
  for (auto it = j.begin(); it != j.end(); ++it) logged_.insert({step, it.key()});
}

void JsonlLog::Write(const nlohmann::json& j) {
  if (!out_.is_open()) return;
  out_ << j.dump() << "\n" << std::flush;
  Remember(j);
}

bool JsonlLog::Has(int64_t step, const std::string& key) const {
  return logged_.count({step, key}) > 0;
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
