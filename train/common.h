// Helpers the trainers and their loop share (loop.cc, stages.cc, distill.cc, teacher.cc): timing,
// key prefixes, the JSONL training log, and the parts of a resumable checkpoint that every trainer
// writes the same way — AdamW moments under "optim.<param>.exp_avg" / ".exp_avg_sq" with the
// per-parameter step counts in the "optim_steps" metadata, and the CPU generator's state under
// "rng.cpu".
#pragma once

#include <ATen/core/Tensor.h>

#include <chrono>
#include <fstream>
#include <nlohmann/json_fwd.hpp>
#include <set>
#include <string>
#include <utility>
#include <vector>

#include "infer/weights/tensor_map.h"
#include "data/core/strings.h"

namespace torch::nn {
class Module;
}  // namespace torch::nn
namespace torch::optim {
class AdamW;
}  // namespace torch::optim

namespace rim::train {

// Seconds of wall time since `since`.
double Seconds(std::chrono::steady_clock::time_point since);

// The entries of `m` whose names do not start with `prefix` (order kept).
weights::TensorMap WithoutPrefix(const weights::TensorMap& m, const std::string& prefix);

// Loads the entries of `tensors` named "<prefix>..." into `module`, the prefix removed (strict:
// a missing, unexpected or misshapen key fails).
void LoadPrefixed(torch::nn::Module& module, const weights::TensorMap& tensors,
                  const std::string& prefix);

// The resumable checkpoint of a run writing to `out_dir`: "<out_dir>/last.safetensors", or ""
// (no checkpoint) when `out_dir` is empty.
std::string LastCheckpoint(const std::string& out_dir);

// One JSON object per line, appended to `path` and flushed after each line; an empty path
// writes nothing (no output folder, or not the writing rank).
//
// A run resumed from its checkpoint at step `resume_step` first drops what the killed run logged
// after that step (entries whose "step" is larger, and a line cut short by the kill), rewriting
// the file atomically, so a resumed log reads as an uninterrupted one: no step twice. A fresh run
// (resume_step 0) keeps only step-0 entries of a run killed before its first checkpoint.
class JsonlLog {
 public:
  explicit JsonlLog(const std::string& path, int64_t resume_step = 0);
  void Write(const nlohmann::json& j);
  // Whether an entry at `step` with the key `key` ("validation", "recall") is in the log (kept
  // from before the resume, or written since): a resumed run does not log it again.
  bool Has(int64_t step, const std::string& key) const;

 private:
  std::ofstream out_;
  std::set<std::pair<int64_t, std::string>> logged_;  // (step, key) of every entry
  void Remember(const nlohmann::json& j);
};

// The default CPU generator's state (what torch::manual_seed sets), for a bit-exact resume.
at::Tensor CpuRngState();
void SetCpuRngState(const at::Tensor& state);

using NamedParameters = std::vector<std::pair<std::string, at::Tensor>>;

// Adds the AdamW moments of the `named` parameters that have optimiser state to `out`
// ("optim.<name>.exp_avg", "optim.<name>.exp_avg_sq") and returns their step counts by name
// (the "optim_steps" metadata).
nlohmann::json SaveAdamWState(const torch::optim::AdamW& opt, const NamedParameters& named,
                              weights::TensorMap& out);

// The inverse of SaveAdamWState: the state of every named parameter listed in `steps`, moved to
// the parameter's device.
void RestoreAdamWState(torch::optim::AdamW& opt, const NamedParameters& named,
                       const weights::TensorMap& in, const nlohmann::json& steps);

}  // namespace rim::train
