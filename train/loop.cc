#include "train/loop.h"

#include <spdlog/spdlog.h>
#include <torch/torch.h>

#include <cstdio>
#include <cstdlib>
#include <filesystem>

#include "data/core/check.h"
#include "data/core/progress.h"
#include "infer/weights/safetensors.h"

namespace rim::train {
namespace fs = std::filesystem;

namespace {

// A double as text that reads back bit-identically (hex float; "-inf" before any validation).
std::string ExactDouble(double v) {
  char buf[64];
  std::snprintf(buf, sizeof(buf), "%a", v);
  return buf;
}

}  // namespace

std::set<int64_t> ValidateEvery(int64_t every, int64_t total) {
  std::set<int64_t> at;
  if (every <= 0) return at;
  for (int64_t s = every; s < total; s += every) at.insert(s);
  return at;
}

Loop::Loop(LoopOptions options, torch::optim::AdamW& opt, NamedParameters named)
    : o_(std::move(options)), opt_(opt), named_(std::move(named)) {
  if (o_.linear_schedule) {
    RIM_CHECK_EQ(o_.base_lr.size(), opt_.param_groups().size())
        << o_.stage << ": one base learning rate per parameter group";
  }
}

Loop::~Loop() = default;

int64_t Loop::Begin() {
  Resume();
  OpenLog();
  return start_step_;
}

int64_t Loop::Resume() {
  if (!o_.out_dir.empty()) fs::create_directories(o_.out_dir);
  last_ = LastCheckpoint(o_.out_dir);
  if (!last_.empty() && fs::exists(last_)) {
    weights::SafetensorsFile ck = weights::ReadSafetensors(last_);
    RIM_CHECK(ck.metadata["stage"] == o_.stage)
        << (o_.wrong_stage ? o_.wrong_stage(last_, ck.metadata["stage"])
                           : last_ + ": checkpoint of stage '" + ck.metadata["stage"] +
                                 "', this run is " + o_.stage);
    if (hooks.load_state) hooks.load_state(ck);
    auto steps = ck.metadata.find("optim_steps");
    RIM_CHECK(steps != ck.metadata.end()) << last_ << ": checkpoint has no optimiser state";
    RestoreAdamWState(opt_, named_, ck.tensors, nlohmann::json::parse(steps->second));
    if (const at::Tensor* rng = ck.tensors.Find("rng.cpu")) SetCpuRngState(*rng);
    if (hooks.load_extra) hooks.load_extra(ck);
    start_step_ = std::stoll(ck.metadata.at("step"));
    if (o_.select_best) {
      best_.value = std::strtod(ck.metadata.at("best_value").c_str(), nullptr);
      best_.step = std::stoll(ck.metadata.at("best_step"));
      if (ck.metadata.count("best_metrics"))
        best_.metrics = nlohmann::json::parse(ck.metadata.at("best_metrics"));
    }
    spdlog::info("{}: resuming from {} at step {}/{}", o_.stage, last_, start_step_,
                 o_.total_steps);
  }
  return start_step_;
}

void Loop::OpenLog() {
  log_ = std::make_unique<JsonlLog>(
      o_.out_dir.empty() || !o_.writer ? "" : o_.out_dir + "/" + o_.stage + "_log.jsonl",
      start_step_);
}

void Loop::LogValidation(int64_t step, const nlohmann::json& metrics) {
  log_->Write({{"stage", o_.stage}, {"step", step}, {o_.validation_key, metrics}});
}

void Loop::Save(int64_t step) {
  if (last_.empty() || !o_.writer) return;
  weights::TensorMap out;
  std::map<std::string, std::string> meta;
  if (hooks.save_state) hooks.save_state(out, meta);
  meta["optim_steps"] = SaveAdamWState(opt_, named_, out).dump();
  out.Set("rng.cpu", CpuRngState());
  if (hooks.save_extra) hooks.save_extra(out);
  meta["stage"] = o_.stage;
  meta["step"] = std::to_string(step);
  if (o_.select_best) {
    meta["best_value"] = ExactDouble(best_.value);
    meta["best_step"] = std::to_string(best_.step);
    meta["best_metrics"] = best_.metrics.dump();
  }
  weights::WriteSafetensors(last_, out, meta);
}

void Loop::Run() {
  RIM_CHECK(log_ != nullptr) << o_.stage << ": Loop::Run before OpenLog";
  RIM_CHECK(static_cast<bool>(hooks.step)) << o_.stage << ": the training loop needs a step";
  const int64_t total = o_.total_steps;
  ProgressBar bar(o_.stage, total - start_step_, o_.progress && o_.writer);
  t0_ = std::chrono::steady_clock::now();
  for (int64_t step = start_step_; step < total; ++step) {
    if (o_.linear_schedule) {
      const int64_t s = o_.schedule_steps;
      const double frac = s > 1 ? double(step) / double(s - 1) : 1.0;
      for (size_t g = 0; g < opt_.param_groups().size(); ++g)
        static_cast<torch::optim::AdamWOptions&>(opt_.param_groups()[g].options())
            .lr(o_.base_lr[g] * (1.0 - (1.0 - o_.end_factor) * frac));
    }
    opt_.zero_grad();
    LoopStep r = hooks.step(step);
    if (r.update) opt_.step();
    const int64_t done = step + 1;
    bar.Update(1, r.postfix);
    nlohmann::json entry = r.entry.is_object() ? r.entry : nlohmann::json::object();
    entry["stage"] = o_.stage;
    entry["step"] = done;
    if (o_.validate_at.count(done)) {
      LoopValidation v = hooks.validate(done, false);
      if (o_.validation_in_step_entry) {
        entry[o_.validation_key] = v.metrics;
        log_->Write(entry);
      } else {
        log_->Write(entry);
        LogValidation(done, v.metrics);
      }
      if (done == total) validated_at_end_ = true;
      if (o_.select_best && v.score > best_.value) {
        best_.value = v.score;
        best_.step = done;
        best_.metrics = v.metrics;
        if (hooks.on_best) hooks.on_best(done);
      }
    } else {
      log_->Write(entry);
    }
    if (done % o_.checkpoint_every == 0 || done == total) Save(done);
  }
  bar.Finish();
}

bool Loop::FinalValidation() {
  if (validated_at_end_) return false;
  LoopValidation v = hooks.validate(o_.total_steps, true);
  if (!log_->Has(o_.total_steps, o_.validation_key)) LogValidation(o_.total_steps, v.metrics);
  return true;
}

}  // namespace rim::train
