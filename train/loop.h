// The training loop of every trainer: pretraining and Stage 1 / Stage 2 (train/stages.cc), the
// teacher (train/teacher.cc) and the decoder distillation (train/distill.cc). A trainer builds its
// models, data and AdamW optimiser, then hands the loop its step and its validation; the loop owns
// the rest of the schedule, the same way for all:
//
//   Begin()   = Resume() + OpenLog(). Resume creates the output folder and resumes from
//             <out>/last.safetensors when it exists (the stage must match: the trainer's refusal
//             otherwise; its model state, the AdamW moments and step counts, the CPU generator,
//             the best validation so far, the trainer's extra state; "<stage>: resuming from
//             <path> at step s/total"); OpenLog opens the JSONL log <out>/<stage>_log.jsonl,
//             which drops what a killed run logged after the checkpoint (train/common.h).
//   Run()     steps from the resumed step to total_steps. Per step: the linear learning-rate
//             decay of each parameter group (base * (1 - (1 - end_factor) * s / (S - 1)) over S
//             = schedule_steps), zero_grad, the trainer's step (forward, backward, gradient
//             reduction), the AdamW update (unless the step says no), the progress bar, the log
//             entry {"stage", "step", trainer's fields}, validation after the steps in
//             validate_at (its metrics in the step's entry, or an entry of their own after it;
//             with select_best, a higher score is a new best: on_best saves the model), and a
//             checkpoint every checkpoint_every steps and after the last one.
//   FinalValidation()  validates after training unless a validation ran after the last step in
//             this run; logged at total_steps unless the log already holds it (a finished run run
//             again).
//
// What stays the trainer's: its batches and their seeded order, the forward/backward of a step
// and its log fields, what it validates and when it validates before training (the retriever
// only on a fresh start, the teacher unless its checkpoint carries the "before" metrics, the
// distillation always), and the files it writes at the end. Checkpoints hold the trainer's state
// (save_state: model tensors and metadata), then "optim.<param>.exp_avg|exp_avg_sq" with the
// metadata "optim_steps", "rng.cpu", the trainer's extra tensors (save_extra), and the metadata
// "stage", "step" and with select_best "best_value" (hex float), "best_step", "best_metrics".
// The run manifest (run.json) is the command's (train/config_flags.h, StartRun).
#pragma once

#include <cstdint>
#include <functional>
#include <limits>
#include <map>
#include <memory>
#include <nlohmann/json.hpp>
#include <set>
#include <string>
#include <utility>
#include <vector>

#include "train/common.h"

namespace rim::weights {
struct SafetensorsFile;
}  // namespace rim::weights

namespace rim::train {

// The steps after which a run of `total` steps validating every `every` steps validates inside
// the loop: the multiples of `every` before `total` (the end's validation follows the loop); none
// when `every` is 0.
std::set<int64_t> ValidateEvery(int64_t every, int64_t total);

struct LoopOptions {
  // Names the checkpoint's "stage", the log entries' "stage", the progress bar and the log file
  // (<out_dir>/<stage>_log.jsonl).
  std::string stage;
  std::string out_dir;  // "": no checkpoint and no log
  bool writer = true;   // this process writes the checkpoint and the log (rank 0)
  int64_t total_steps = 0;
  // Linear decay of each parameter group's learning rate from base_lr[g] to base_lr[g] *
  // end_factor over schedule_steps steps (the retriever and the teacher: total_steps; the
  // distillation: every epoch's steps, so that max_steps cuts it like a kill).
  bool linear_schedule = false;
  double end_factor = 1;
  int64_t schedule_steps = 0;
  std::vector<double> base_lr;  // one per parameter group
  int checkpoint_every = 1;
  bool progress = true;
  std::set<int64_t> validate_at;              // steps after which Run validates
  std::string validation_key = "validation";  // the log key of a validation's metrics
  // true: an in-loop validation's metrics join the step's log entry; false: an entry of their own
  // {"stage", "step", validation_key} after the step's.
  bool validation_in_step_entry = true;
  bool select_best = false;  // keep the best validation score (higher is better)
  // The refusal of a checkpoint of another stage, from its path and the stage it names.
  std::function<std::string(const std::string& path, const std::string& found)> wrong_stage;
};

// The loop options every trainer's options give the same way (their fields of the same names):
// the folder, the linear schedule over `total_steps`, one learning rate, the checkpoint interval
// and the progress bar. The trainer sets the rest (writer, groups, validations, ...).
template <typename TrainerOptions>
LoopOptions LoopOptionsFrom(const TrainerOptions& o, std::string stage, int64_t total_steps) {
  LoopOptions lo;
  lo.stage = std::move(stage);
  lo.out_dir = o.out_dir;
  lo.total_steps = total_steps;
  lo.linear_schedule = o.linear_schedule;
  lo.end_factor = o.end_factor;
  lo.schedule_steps = total_steps;
  lo.base_lr = {o.lr};
  lo.checkpoint_every = o.checkpoint_every;
  lo.progress = o.progress;
  return lo;
}

struct LoopStep {
  bool update = true;    // false: no optimiser update this step (nothing to learn from)
  std::string postfix;   // the progress bar's
  nlohmann::json entry;  // the log entry's fields besides "stage" and "step"
};

struct LoopValidation {
  nlohmann::json metrics;  // logged under validation_key
  double score = 0;        // select_best: higher is better
};

struct LoopHooks {
  // The optimiser step after `step` steps (zero_grad done, the update follows).
  std::function<LoopStep(int64_t step)> step;
  // A validation after `step` steps; `final`: the one after the loop (FinalValidation).
  std::function<LoopValidation(int64_t step, bool final)> validate;
  std::function<void(int64_t step)> on_best;  // select_best: after a new best
  // The checkpoint: the trainer's model tensors and metadata first, its extra tensors after the
  // optimiser state and the generator; on resume, the same parts in the same order.
  std::function<void(weights::TensorMap& out, std::map<std::string, std::string>& meta)> save_state;
  std::function<void(weights::TensorMap& out)> save_extra;
  std::function<void(const weights::SafetensorsFile&ck)> load_state, load_extra;
};

class Loop {
 public:
  struct Best {
    double value = -std::numeric_limits<double>::infinity();
    int64_t step = 0;
    nlohmann::json metrics;  // null until a validation was the best
  };

  // `opt` over the `named` trainable parameters (not owned). Set `hooks` before Begin.
  Loop(LoopOptions options, torch::optim::AdamW& opt, NamedParameters named);
  ~Loop();
  LoopHooks hooks;

  // Creates the output folder, resumes from its checkpoint when there is one and opens the log;
  // returns the step the run starts from (0: fresh). Begin() = Resume() + OpenLog(), which a
  // trainer calls apart when it builds something in between (the teacher: its data).
  int64_t Begin();
  int64_t Resume();
  void OpenLog();
  void Run();
  // Returns whether it validated.
  bool FinalValidation();

  // Writes {"stage", "step", validation_key: metrics} to the log.
  void LogValidation(int64_t step, const nlohmann::json& metrics);
  JsonlLog& log() { return *log_; }
  int64_t start_step() const { return start_step_; }
  const Best& best() const { return best_; }
  // Seconds since Run began.
  double seconds() const { return Seconds(t0_); }

 private:
  void Save(int64_t step);

  LoopOptions o_;
  torch::optim::AdamW& opt_;
  NamedParameters named_;
  std::string last_;
  int64_t start_step_ = 0;
  bool validated_at_end_ = false;  // in this run, after the last step
  Best best_;
  std::unique_ptr<JsonlLog> log_;
  std::chrono::steady_clock::time_point t0_ = std::chrono::steady_clock::now();
};

}  // namespace rim::train
