#include "train/teacher_commands.h"

#include <CLI/CLI.hpp>
#include <spdlog/spdlog.h>
#include <torch/torch.h>

#include <algorithm>
#include <cstdio>
#include <iostream>
#include <nlohmann/json.hpp>

#include "data/core/check.h"
#include "data/core/cli_checks.h"
#include "data/core/fs.h"
#include "data/db/pairs.h"
#include "infer/core/device.h"
#include "train/config_flags.h"
#include "train/teacher.h"

namespace rim {
namespace {

// The teacher's options, each registered once (flag, config key, manifest). The teacher trains
// in float32 with its own freeze switches (--freeze-vgg, --no-detector, --no-descriptor).
void AddTeacherOptions(train::OptionSet<train::TeacherOptions>& s) {
  using O = train::TeacherOptions;
  auto linear = [](const O& o) { return o.linear_schedule; };
  s.Add<double>("lr", [](O& o) -> double& { return o.lr; }, {"--lr", "AdamW learning rate"});
  s.Add<double>("weight_decay", [](O& o) -> double& { return o.weight_decay; },
                {"--weight-decay", "AdamW weight decay"});
  s.Add<int>("batch", [](O& o) -> int& { return o.batch; }, {"--batch", "pairs per step"});
  s.Add<int>("epochs", [](O& o) -> int& { return o.epochs; },
             {"--epochs", "passes over the pairs"});
  // As every trainer's (docs/workflow.md): it was a config key only, and the flag was refused.
  s.Add<bool>("linear_schedule", [](O& o) -> bool& { return o.linear_schedule; },
              {"--linear-schedule", "linear learning-rate decay (true/false)"});
  s.Add<double>(
      "end_factor", [](O& o) -> double& { return o.end_factor; },
      {"--end-factor", "--linear-schedule: the last step's learning rate is lr * end_factor", true,
       "", linear});
  s.Add<int>("max_steps", [](O& o) -> int& { return o.max_steps; },
             {"--max-steps", "stop after this many steps (0: all epochs)", true, "", linear});
  s.Add<uint64_t>("seed", [](O& o) -> uint64_t& { return o.seed; },
                  {"--seed", "seed of the order, sampling and fresh weights"});
  s.Add<int>("height", [](O& o) -> int& { return o.height; },
             {"--height", "network input height (multiple of 14)", true, "size"});
  s.Add<int>("width", [](O& o) -> int& { return o.width; },
             {"--width", "network input width (multiple of 14)"});
  s.AddSwitchOff("cache_tokens", [](O& o) -> bool& { return o.cache_tokens; },
                 {"--no-cache", "recompute the frozen DINOv2 every step", false});
  s.Add<int>("checkpoint_every", [](O& o) -> int& { return o.checkpoint_every; },
             {"--checkpoint-every", "steps between checkpoints", false});
  s.Add<int>("validate_every", [](O& o) -> int& { return o.validate_every; },
             {"--validate-every", "steps between validations (0: end)", false});
  s.Add<int>("num_keypoints", [](O& o) -> int& { return o.num_keypoints; },
             {"--keypoints", "sampled keypoints per image (descriptor loss)"});
  s.Add<double>("match_fraction", [](O& o) -> double& { return o.match_fraction; }, {});
  s.Add<double>("exclusion_px", [](O& o) -> double& { return o.exclusion_px; }, {});
  s.Add<double>("inv_temperature", [](O& o) -> double& { return o.dual_softmax.inv_temperature; },
                {"--inv-temp", "dual-softmax inverse temperature"});
  s.Add<int>("detector_targets", [](O& o) -> int& { return o.detector_targets; },
             {"--detector-targets", "Shi-Tomasi corners per image for the detector targets"});
  s.Add<double>("target_radius_px", [](O& o) -> double& { return o.target_radius_px; }, {});
  s.Add<double>("detector_weight", [](O& o) -> double& { return o.detector_weight; },
                {"--detector-weight", "weight of the detector loss"});
  s.AddSwitchOff("train_descriptor", [](O& o) -> bool& { return o.train_descriptor; },
                 {"--no-descriptor", "train the detector only"});
  s.AddSwitchOff("train_detector", [](O& o) -> bool& { return o.train_detector; },
                 {"--no-detector", "train the descriptor only"});
  s.AddSwitchOff("train_vgg", [](O& o) -> bool& { return o.train_vgg; },
                 {"--freeze-vgg", "keep the VGG streams fixed (decoders only)"});
  s.Add<double>("vgg_lr_factor", [](O& o) -> double& { return o.vgg_lr_factor; },
                {"--vgg-lr-factor", "VGG learning rate / decoder learning rate"});
  s.Add<bool>("swap_pairs", [](O& o) -> bool& { return o.swap_pairs; }, {});
  s.Add<int>("val_keypoints", [](O& o) -> int& { return o.val_keypoints; },
             {"--val-keypoints", "detections per image in validation", false});
  s.Add<double>("val_threshold_px", [](O& o) -> double& { return o.val_threshold_px; },
                {nullptr, "", false});
}

void PrintMetricsRow(const char* name, double before, double after, bool have_before) {
  char line[128];
  if (have_before) {
    std::snprintf(line, sizeof(line), "  %-24s %7.3f -> %7.3f\n", name, before, after);
  } else {
    std::snprintf(line, sizeof(line), "  %-24s %7.3f\n", name, after);
  }
  std::cout << line;
}

}  // namespace

void AddTeacherCommands(CLI::App& app, const GlobalOptions& global) {
  CLI::App* train_cmd = nullptr;
  for (CLI::App* s : app.get_subcommands([](CLI::App*) { return true; })) {
    if (s->get_name() == "train") train_cmd = s;
  }
  if (!train_cmd) train_cmd = app.add_subcommand("train", "training");
  auto* c = train_cmd->add_subcommand(
      "teacher", "DeDoDe-G descriptor + detector on rendered correspondences (rim pairs)");
  struct Args {
    std::string config, pairs, val_pairs, out, preset = "tiny", descriptor, dinov2, detector;
    bool overwrite = false;
  };
  auto a = std::make_shared<Args>();
  auto s = std::make_shared<train::OptionSet<train::TeacherOptions>>();
  AddTeacherOptions(*s);
  c->add_option("--config", a->config, "JSON config (option names as keys)");
  c->add_option("--pairs", a->pairs, "training pairs file (rim pairs)")->required();
  c->add_option("--val-pairs", a->val_pairs,
                "held-out pairs file: precision / repeatability before and after");
  c->add_option(
       "--out", a->out,
       "output folder (descriptor.safetensors, detector.safetensors, log, last.safetensors)")
      ->required();
  c->add_option("--model", a->preset, "preset of the parts not loaded: tiny | paper")
      ->capture_default_str();
  c->add_option("--descriptor", a->descriptor,
                "start descriptor: dedode_descriptor_G.pth or our descriptor.safetensors");
  c->add_option("--dinov2", a->dinov2, "the descriptor's DINOv2: dinov2_vitl14_pretrain.pth");
  c->add_option("--detector", a->detector,
                "start detector: dedode_detector_L.pth or our detector.safetensors");
  s->AddFlags(c);
  c->add_flag("--overwrite", a->overwrite,
              "start over in --out (its earlier run's checkpoint, log and models are removed); "
              "without it a run resumes only with the request it was started with (run.json)");
  c->callback([a, s, &global] {
    train::TeacherOptions opt;
    s->Resolve(a->config, opt);  // the config file, then the flags given explicitly
    opt.out_dir = a->out;
    opt.device = ParseDevice(global.device);
    opt.progress = !global.quiet;
    opt.Check();  // before anything is written into --out
    nlohmann::json request = s->Request(opt);
    request["precision"] = PrecisionName(opt.precision);  // float32: not an option of the teacher
    request["model"] = a->preset;
    train::CheckRunPaths(
        "rim train teacher", a->out,
        {"last.safetensors", "teacher_log.jsonl", "descriptor.safetensors", "detector.safetensors"},
        {a->config, a->pairs, a->val_pairs, a->descriptor, a->dinov2, a->detector});
    const OutputLock lock = train::StartRun(a->out, "rim train teacher", request,
                                            {{"--pairs", InputFingerprint(a->pairs)},
                                             {"--descriptor", InputFingerprint(a->descriptor)},
                                             {"--dinov2", InputFingerprint(a->dinov2)},
                                             {"--detector", InputFingerprint(a->detector)}},
                                            a->overwrite,
                                            {"last.safetensors", "teacher_log.jsonl",
                                             "descriptor.safetensors", "detector.safetensors"});
    // A run that fails on its inputs before its first checkpoint leaves no run.json behind.
    const train::FailedStartCleanup cleanup(
        a->out, {"last.safetensors", "descriptor.safetensors", "detector.safetensors"});
    train::TeacherModels models =
        train::LoadTeacherModels(a->preset, opt.seed, a->descriptor, a->dinov2, a->detector);
    const auto pairs = train::TeacherPairsFromRows(ReadPairsCsv(a->pairs));
    std::vector<train::TeacherPair> val;
    if (!a->val_pairs.empty()) {
      val = train::TeacherPairsFromRows(ReadPairsCsv(a->val_pairs));
      RIM_CHECK(!val.empty()) << "rim train teacher: --val-pairs '" << a->val_pairs
                              << "' holds no pairs (validation would be skipped silently); leave "
                                 "it out to train without validation";
    }
    const train::TeacherReport r = train::TrainTeacher(models, pairs, val, opt);
    std::cout << "teacher: " << r.steps << " steps"
              << (r.resumed_from ? " (resumed at " + std::to_string(r.resumed_from) + ")" : "")
              << " on " << pairs.size() << " pairs at " << opt.width << "x" << opt.height << ", "
              << 1000 * r.seconds_per_step << " ms/step (batch "
              << std::min<size_t>(static_cast<size_t>(opt.batch), pairs.size())
              << (static_cast<size_t>(opt.batch) > pairs.size()
                      ? " = every pair: --batch " + std::to_string(opt.batch) + " is more"
                      : std::string())
              << "), data + token cache " << r.cache_seconds << " s; final loss " << r.final_loss
              << " (descriptor " << r.final_descriptor_loss << ", detector "
              << r.final_detector_loss << ")\n";
    if (r.after.pairs > 0) {
      const bool b = r.before.pairs > 0;
      std::cout << "  validation on " << r.after.pairs << " held-out pairs (" << opt.val_keypoints
                << " detections/image, " << opt.val_threshold_px << " px)"
                << (b ? ": before -> after" : "") << "\n";
      PrintMetricsRow("MNN match precision", r.before.precision, r.after.precision, b);
      PrintMetricsRow("correct matches / pair", r.before.correct, r.after.correct, b);
      PrintMetricsRow("detector repeatability", r.before.repeatability, r.after.repeatability, b);
      PrintMetricsRow("Shi-Tomasi repeatability", r.before.corner_repeatability,
                      r.after.corner_repeatability, b);
    }
    std::cout << "  descriptor: " << r.descriptor_checkpoint
              << "\n  detector:   " << r.detector_checkpoint << "\n";
  });
  RequireFiniteFloats(app);  // no inf or NaN in any float option (data/core/cli_checks.h)
}

}  // namespace rim
