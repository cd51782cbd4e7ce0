// train::Loop on a one-parameter problem: the schedule of validations and checkpoints, the log,
// best-model selection, a killed run resumed to the same weights and log, and the refusal of
// another stage's checkpoint.
#include "train/loop.h"

#include <gtest/gtest.h>
#include <torch/torch.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <stdexcept>

#include "data/core/fs.h"
#include "infer/weights/safetensors.h"
#include "tests/test_util.h"

namespace rim::train {
namespace {
namespace fs = std::filesystem;

#define EXPECT_HAS(text, words) \
  EXPECT_NE(std::string(text).find(words), std::string::npos) << (text)

struct Problem {
  at::Tensor w = torch::zeros({1}, torch::requires_grad());
  torch::optim::AdamW opt{std::vector<at::Tensor>{w}, torch::optim::AdamWOptions(0.5)};
  std::vector<int64_t> validated, bests;
};

// Six steps, validating after steps 2 and 4 (its own log entries), a checkpoint every 2 steps, the
// best score kept, a linear schedule.
LoopOptions Options(const std::string& out, const std::string& stage = "toy") {
  LoopOptions lo;
  lo.stage = stage;
  lo.out_dir = out;
  lo.total_steps = 6;
  lo.linear_schedule = true;
  lo.end_factor = 0.2;
  lo.schedule_steps = 6;
  lo.base_lr = {0.5};
  lo.checkpoint_every = 2;
  lo.progress = false;
  lo.validate_at = ValidateEvery(2, 6);
  lo.validation_in_step_entry = false;
  lo.select_best = true;
  return lo;
}

// Trains (w - 3)^2 plus noise from the CPU generator (so a resume must restore it), score
// -|w - 3|; the step after `kill_after` steps throws.
void Train(Problem& p, const std::string& out, int64_t kill_after = -1) {
  Loop loop(Options(out), p.opt, {{"w", p.w}});
  loop.hooks.load_state = [&](const weights::SafetensorsFile& ck) {
    torch::NoGradGuard ng;
    p.w.copy_(ck.tensors.At("w"));
  };
  loop.hooks.save_state = [&](weights::TensorMap& t, std::map<std::string, std::string>&) {
    t.Set("w", p.w.detach().clone());
  };
  loop.hooks.step = [&](int64_t step) {
    if (step == kill_after) throw std::runtime_error("killed");
    at::Tensor loss = (p.w - 3 + 0.01 * torch::randn({1})).pow(2).sum();
    loss.backward();
    LoopStep r;
    r.entry = {{"loss", loss.item<double>()}};
    return r;
  };
  loop.hooks.validate = [&](int64_t step, bool) {
    p.validated.push_back(step);
    return LoopValidation{{{"w", p.w.item<double>()}}, -std::abs(p.w.item<double>() - 3)};
  };
  loop.hooks.on_best = [&](int64_t step) { p.bests.push_back(step); };
  loop.Begin();
  loop.Run();
  loop.FinalValidation();
}

TEST(Loop, ValidatesChecksAndLogsOnItsScheduleAndAResumedRunEndsTheSame) {
  const std::string a = test::MakeTempDir("loop-a"), b = test::MakeTempDir("loop-b");
  torch::manual_seed(7);
  Problem whole;
  Train(whole, a);
  EXPECT_EQ(whole.validated, (std::vector<int64_t>{2, 4, 6}));  // 6: the final validation
  EXPECT_EQ(whole.bests, (std::vector<int64_t>{2, 4}));         // the final one does not compete
  EXPECT_TRUE(fs::exists(a + "/last.safetensors"));
  const std::string log = ReadFileToString(a + "/toy_log.jsonl");
  // Six step entries, the two in-loop validations after theirs, and the final one.
  EXPECT_EQ(std::count(log.begin(), log.end(), '\n'), 9);
  EXPECT_NE(log.find(R"({"stage":"toy","step":2,"validation":{"w":)"), std::string::npos) << log;

  torch::manual_seed(7);
  Problem killed;
  EXPECT_HAS(test::ErrorOf([&] { Train(killed, b, 3); }), "NOT A rim::Error: killed");
  torch::manual_seed(123);  // the resumed run restores the generator from the checkpoint
  Problem resumed;
  Train(resumed, b);
  EXPECT_EQ(resumed.w.item<float>(), whole.w.item<float>());
  EXPECT_TRUE(at::equal(resumed.w, whole.w));
  EXPECT_EQ(ReadFileToString(b + "/toy_log.jsonl"), log);
  EXPECT_EQ(resumed.bests, (std::vector<int64_t>{4}));  // step 2's best came from the checkpoint
  fs::remove_all(a);
  fs::remove_all(b);
}

TEST(Loop, AnotherStagesCheckpointIsRefusedWithTheTrainersMessage) {
  const std::string a = test::MakeTempDir("loop-stage");
  Problem p;
  Train(p, a);
  Problem q;
  LoopOptions lo = Options(a, "other");
  Loop plain(lo, q.opt, {{"w", q.w}});
  EXPECT_HAS(test::ErrorOf([&] { plain.Begin(); }), "checkpoint of stage 'toy', this run is other");
  lo.wrong_stage = [](const std::string& path, const std::string& found) {
    return path + ": not an other checkpoint (" + found + ")";
  };
  Loop custom(lo, q.opt, {{"w", q.w}});
  EXPECT_HAS(test::ErrorOf([&] { custom.Begin(); }),
             "last.safetensors: not an other checkpoint (toy)");
  fs::remove_all(a);
}

TEST(Loop, ValidateEveryStopsBeforeTheEnd) {
  EXPECT_EQ(ValidateEvery(0, 10), std::set<int64_t>{});
  EXPECT_EQ(ValidateEvery(3, 9), (std::set<int64_t>{3, 6}));
  EXPECT_EQ(ValidateEvery(3, 10), (std::set<int64_t>{3, 6, 9}));
}

}  // namespace
}  // namespace rim::train
