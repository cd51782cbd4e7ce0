#include "train/teacher_commands.h"

#include <CLI/CLI.hpp>
#include <spdlog/spdlog.h>
#include <torch/torch.h>

#include <cstdio>
#include <iostream>
#include <nlohmann/json.hpp>
#include <set>

#include "data/core/check.h"
#include "data/core/fs.h"
#include "data/db/pairs.h"
#include "train/config_flags.h"
#include "train/teacher.h"

namespace rim {
namespace {

using train::FromJson;

// The JSON config (keys = option names), applied before the flags.
void ApplyTeacherConfig(const std::string& path, train::TeacherOptions& o) {
  static const std::set<std::string> known = {"lr",
                                              "weight_decay",
                                              "batch",
                                              "epochs",
                                              "linear_schedule",
                                              "end_factor",
                                              "seed",
                                              "height",
                                              "width",
                                              "cache_tokens",
                                              "checkpoint_every",
                                              "validate_every",
                                              "max_steps",
                                              "num_keypoints",
                                              "match_fraction",
                                              "exclusion_px",
                                              "inv_temperature",
                                              "detector_targets",
                                              "target_radius_px",
                                              "detector_weight",
                                              "train_descriptor",
                                              "train_detector",
                                              "train_vgg",
                                              "vgg_lr_factor",
                                              "swap_pairs",
                                              "val_keypoints",
                                              "val_threshold_px"};
  train::ApplyJsonConfig(path, known, [&](const nlohmann::json& j) {
    train::TrainOptionsFromJson(j, o);  // "accumulate" and "freeze*" are not teacher keys
    FromJson(j, "num_keypoints", o.num_keypoints);
    FromJson(j, "match_fraction", o.match_fraction);
    FromJson(j, "exclusion_px", o.exclusion_px);
    FromJson(j, "inv_temperature", o.dual_softmax.inv_temperature);
    FromJson(j, "detector_targets", o.detector_targets);
    FromJson(j, "target_radius_px", o.target_radius_px);
    FromJson(j, "detector_weight", o.detector_weight);
    FromJson(j, "train_descriptor", o.train_descriptor);
    FromJson(j, "train_detector", o.train_detector);
    FromJson(j, "train_vgg", o.train_vgg);
    FromJson(j, "vgg_lr_factor", o.vgg_lr_factor);
    FromJson(j, "swap_pairs", o.swap_pairs);
    FromJson(j, "val_keypoints", o.val_keypoints);
    FromJson(j, "val_threshold_px", o.val_threshold_px);
  });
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
    bool no_cache = false, no_detector = false, no_descriptor = false, freeze_vgg = false,
         overwrite = false;
  };
  auto a = std::make_shared<Args>();
  auto overrides = std::make_shared<std::vector<train::OptionOverride<train::TeacherOptions>>>();
  auto& ov = *overrides;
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
  using O = train::TeacherOptions;
  train::Flag<double>(
      c, ov, "--lr", [](O& o) -> double& { return o.lr; }, "AdamW learning rate");
  train::Flag<double>(
      c, ov, "--weight-decay", [](O& o) -> double& { return o.weight_decay; },
      "AdamW weight decay");
  train::Flag<int>(
      c, ov, "--batch", [](O& o) -> int& { return o.batch; }, "pairs per step");
  train::Flag<int>(
      c, ov, "--epochs", [](O& o) -> int& { return o.epochs; }, "passes over the pairs");
  train::Flag<int>(
      c, ov, "--max-steps", [](O& o) -> int& { return o.max_steps; },
      "stop after this many steps (0: all epochs)");
  train::Flag<uint64_t>(
      c, ov, "--seed", [](O& o) -> uint64_t& { return o.seed; },
      "seed of the order, sampling and fresh weights");
  train::Flag<int>(
      c, ov, "--height", [](O& o) -> int& { return o.height; },
      "network input height (multiple of 14)");
  train::Flag<int>(
      c, ov, "--width", [](O& o) -> int& { return o.width; },
      "network input width (multiple of 14)");
  train::Flag<int>(
      c, ov, "--keypoints", [](O& o) -> int& { return o.num_keypoints; },
      "sampled keypoints per image (descriptor loss)");
  train::Flag<double>(
      c, ov, "--inv-temp", [](O& o) -> double& { return o.dual_softmax.inv_temperature; },
      "dual-softmax inverse temperature");
  train::Flag<int>(
      c, ov, "--detector-targets", [](O& o) -> int& { return o.detector_targets; },
      "Shi-Tomasi corners per image for the detector targets");
  train::Flag<double>(
      c, ov, "--detector-weight", [](O& o) -> double& { return o.detector_weight; },
      "weight of the detector loss");
  train::Flag<int>(
      c, ov, "--val-keypoints", [](O& o) -> int& { return o.val_keypoints; },
      "detections per image in validation");
  train::Flag<int>(
      c, ov, "--checkpoint-every", [](O& o) -> int& { return o.checkpoint_every; },
      "steps between checkpoints");
  train::Flag<int>(
      c, ov, "--validate-every", [](O& o) -> int& { return o.validate_every; },
      "steps between validations (0: end)");
  train::Flag<double>(
      c, ov, "--vgg-lr-factor", [](O& o) -> double& { return o.vgg_lr_factor; },
      "VGG learning rate / decoder learning rate");
  c->add_flag("--freeze-vgg", a->freeze_vgg, "keep the VGG streams fixed (decoders only)");
  c->add_flag("--no-detector", a->no_detector, "train the descriptor only");
  c->add_flag("--no-descriptor", a->no_descriptor, "train the detector only");
  c->add_flag("--no-cache", a->no_cache, "recompute the frozen DINOv2 every step");
  c->add_flag("--overwrite", a->overwrite,
              "start over in --out (its earlier run's checkpoint, log and models are removed); "
              "without it a run "
              "resumes only with the request it was started with (run.json)");
  c->callback([=, &global] {
    train::TeacherOptions opt;
    ApplyTeacherConfig(a->config, opt);
    for (const auto& f : *overrides) f(opt);  // flags given explicitly override the config file
    if (a->freeze_vgg) opt.train_vgg = false;
    if (a->no_detector) opt.train_detector = false;
    if (a->no_descriptor) opt.train_descriptor = false;
    if (a->no_cache) opt.cache_tokens = false;
    opt.out_dir = a->out;
    opt.device = global.device;
    opt.progress = !global.quiet;
    opt.Check();  // before anything is written into --out
    nlohmann::json request = train::TrainOptionsRequest(opt);
    request.erase("accumulate");  // not teacher options
    request.erase("freeze");
    request.erase("freeze_blocks");
    request["width"] = opt.width;
    request["model"] = a->preset;
    request["num_keypoints"] = opt.num_keypoints;
    request["match_fraction"] = opt.match_fraction;
    request["exclusion_px"] = opt.exclusion_px;
    request["inv_temperature"] = opt.dual_softmax.inv_temperature;
    request["detector_targets"] = opt.detector_targets;
    request["target_radius_px"] = opt.target_radius_px;
    request["detector_weight"] = opt.detector_weight;
    request["train_descriptor"] = opt.train_descriptor;
    request["train_detector"] = opt.train_detector;
    request["train_vgg"] = opt.train_vgg;
    request["vgg_lr_factor"] = opt.vgg_lr_factor;
    request["swap_pairs"] = opt.swap_pairs;
    const OutputLock lock = train::StartRun(a->out, "rim train teacher", request,
                                            {{"--pairs", InputFingerprint(a->pairs)},
                                             {"--descriptor", InputFingerprint(a->descriptor)},
                                             {"--dinov2", InputFingerprint(a->dinov2)},
                                             {"--detector", InputFingerprint(a->detector)}},
                                            a->overwrite,
                                            {"last.safetensors", "teacher_log.jsonl",
                                             "descriptor.safetensors", "detector.safetensors"});
    train::TeacherModels models =
        train::LoadTeacherModels(a->preset, opt.seed, a->descriptor, a->dinov2, a->detector);
    const auto pairs = train::TeacherPairsFromRows(ReadPairsCsv(a->pairs));
    std::vector<train::TeacherPair> val;
    if (!a->val_pairs.empty()) val = train::TeacherPairsFromRows(ReadPairsCsv(a->val_pairs));
    const train::TeacherReport r = train::TrainTeacher(models, pairs, val, opt);
    std::cout << "teacher: " << r.steps << " steps"
              << (r.resumed_from ? " (resumed at " + std::to_string(r.resumed_from) + ")" : "")
              << " on " << pairs.size() << " pairs at " << opt.width << "x" << opt.height << ", "
              << 1000 * r.seconds_per_step << " ms/step (batch " << opt.batch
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
}

}  // namespace rim
