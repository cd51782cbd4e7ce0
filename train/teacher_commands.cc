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
#include "data/core/cli_options.h"
#include "data/core/fs.h"
#include "data/db/pairs.h"
#include "infer/core/device.h"
#include "train/config_flags.h"
#include "train/teacher.h"

namespace rim {
namespace {

// The teacher's options, each registered once under one name (the config key and, dashed, the
// flag). The teacher trains in float32 with its own freeze switches (--no-train-vgg,
// --no-train-detector, --no-train-descriptor); the flags it had before stay accepted (aliases).
void AddTeacherOptions(train::OptionSet<train::TeacherOptions>& s) {
  using O = train::TeacherOptions;
  auto linear = [](const O& o) { return o.linear_schedule; };
  s.Add("lr", &O::lr, "AdamW learning rate");
  s.Add("weight_decay", &O::weight_decay, "AdamW weight decay");
  s.Add("batch", &O::batch, "pairs per step");
  s.Add("epochs", &O::epochs, "passes over the pairs");
  // As every trainer's (docs/workflow.md): it was a config key only, and the flag was refused.
  s.Add("linear_schedule", &O::linear_schedule, "linear learning-rate decay (true/false)");
  s.Add("end_factor", &O::end_factor,
        "--linear-schedule: the last step's learning rate is lr * end_factor")
      .RecordIf(linear);
  s.Add("max_steps", &O::max_steps, "stop after this many steps (0: all epochs)").RecordIf(linear);
  s.Add("seed", &O::seed, SeedHelp("the order, sampling and fresh weights").c_str())
      .Check(SeedRange());
  s.Add("height", &O::height, "network input height (multiple of 14)").RecordAs("size");
  s.Add("width", &O::width, "network input width (multiple of 14)");
  s.AddSwitchOff("cache_tokens", &O::cache_tokens, "recompute the frozen DINOv2 every step")
      .Alias("--no-cache")
      .NotRecorded();
  s.Add("checkpoint_every", &O::checkpoint_every, "steps between checkpoints").NotRecorded();
  s.Add("validate_every", &O::validate_every, "steps between validations (0: end)").NotRecorded();
  s.Add("num_keypoints", &O::num_keypoints, "sampled keypoints per image (descriptor loss)")
      .Alias("--keypoints");
  s.Add("match_fraction", &O::match_fraction);
  s.Add("exclusion_px", &O::exclusion_px);
  s.Add("inv_temperature", &O::dual_softmax, &losses::DualSoftmaxLossOptions::inv_temperature,
        "dual-softmax inverse temperature")
      .Alias("--inv-temp");
  s.Add("detector_targets", &O::detector_targets,
        "Shi-Tomasi corners per image for the detector targets");
  s.Add("target_radius_px", &O::target_radius_px);
  s.Add("detector_weight", &O::detector_weight, "weight of the detector loss");
  s.AddSwitchOff("train_descriptor", &O::train_descriptor, "train the detector only")
      .Alias("--no-descriptor");
  s.AddSwitchOff("train_detector", &O::train_detector, "train the descriptor only")
      .Alias("--no-detector");
  s.AddSwitchOff("train_vgg", &O::train_vgg, "keep the VGG streams fixed (decoders only)")
      .Alias("--freeze-vgg");
  s.Add("vgg_lr_factor", &O::vgg_lr_factor, "VGG learning rate / decoder learning rate");
  s.Add("swap_pairs", &O::swap_pairs);
  s.Add("val_keypoints", &O::val_keypoints, "detections per image in validation").NotRecorded();
  s.Add("val_threshold_px", &O::val_threshold_px).NotRecorded();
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
