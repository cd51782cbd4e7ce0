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
#include "train/teacher.h"

namespace rim {
namespace {

template <typename T>
void FromJson(const nlohmann::json& j, const char* key, T& value) {
  if (j.contains(key)) value = j.at(key).get<T>();
}

// The JSON config (keys = option names), applied before the flags.
void ApplyTeacherConfig(const std::string& path, train::TeacherOptions& o) {
  if (path.empty()) return;
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(ReadFileToString(path));
  } catch (const nlohmann::json::exception& e) {
    RIM_FAIL() << path << ": malformed JSON config: " << e.what();
  }
  static const std::set<std::string> known = {
      "lr", "weight_decay", "batch", "epochs", "linear_schedule", "end_factor", "seed", "height", "width",
      "cache_tokens", "checkpoint_every", "validate_every", "max_steps", "num_keypoints", "match_fraction",
      "exclusion_px", "inv_temperature", "detector_targets", "target_radius_px", "detector_weight",
      "train_descriptor", "train_detector", "train_vgg", "vgg_lr_factor", "swap_pairs", "val_keypoints", "val_threshold_px"};
  for (auto it = j.begin(); it != j.end(); ++it) {
    RIM_CHECK(known.count(it.key())) << path << ": unknown option '" << it.key() << "'";
  }
  try {
    FromJson(j, "lr", o.lr);
    FromJson(j, "weight_decay", o.weight_decay);
    FromJson(j, "batch", o.batch);
    FromJson(j, "epochs", o.epochs);
    FromJson(j, "linear_schedule", o.linear_schedule);
    FromJson(j, "end_factor", o.end_factor);
    FromJson(j, "seed", o.seed);
    FromJson(j, "height", o.height);
    FromJson(j, "width", o.width);
    FromJson(j, "cache_tokens", o.cache_tokens);
    FromJson(j, "checkpoint_every", o.checkpoint_every);
    FromJson(j, "validate_every", o.validate_every);
    FromJson(j, "max_steps", o.max_steps);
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
  } catch (const nlohmann::json::exception& e) {
    RIM_FAIL() << path << ": wrong value type: " << e.what();
  }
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
  auto* c = train_cmd->add_subcommand("teacher", "DeDoDe-G descriptor + detector on rendered correspondences (rim pairs)");
  struct Args {
    std::string config, pairs, val_pairs, out, preset = "tiny", descriptor, dinov2, detector;
    bool no_cache = false, no_detector = false, no_descriptor = false, freeze_vgg = false;
  };
  auto a = std::make_shared<Args>();
  auto o = std::make_shared<train::TeacherOptions>();
  c->add_option("--config", a->config, "JSON config (option names as keys)");
  c->add_option("--pairs", a->pairs, "training pairs file (rim pairs)")->required();
  c->add_option("--val-pairs", a->val_pairs, "held-out pairs file: precision / repeatability before and after");
  c->add_option("--out", a->out, "output folder (descriptor.safetensors, detector.safetensors, log, last.safetensors)")->required();
  c->add_option("--model", a->preset, "preset of the parts not loaded: tiny | paper")->capture_default_str();
  c->add_option("--descriptor", a->descriptor, "start descriptor: dedode_descriptor_G.pth or our descriptor.safetensors");
  c->add_option("--dinov2", a->dinov2, "the descriptor's DINOv2: dinov2_vitl14_pretrain.pth");
  c->add_option("--detector", a->detector, "start detector: dedode_detector_L.pth or our detector.safetensors");
  c->add_option("--lr", o->lr, "AdamW learning rate");
  c->add_option("--weight-decay", o->weight_decay, "AdamW weight decay");
  c->add_option("--batch", o->batch, "pairs per step");
  c->add_option("--epochs", o->epochs, "passes over the pairs");
  c->add_option("--max-steps", o->max_steps, "stop after this many steps (0: all epochs)");
  c->add_option("--seed", o->seed, "seed of the order, sampling and fresh weights");
  c->add_option("--height", o->height, "network input height (multiple of 14)");
  c->add_option("--width", o->width, "network input width (multiple of 14)");
  c->add_option("--keypoints", o->num_keypoints, "sampled keypoints per image (descriptor loss)");
  c->add_option("--inv-temp", o->dual_softmax.inv_temperature, "dual-softmax inverse temperature");
  c->add_option("--detector-targets", o->detector_targets, "Shi-Tomasi corners per image for the detector targets");
  c->add_option("--detector-weight", o->detector_weight, "weight of the detector loss");
  c->add_option("--val-keypoints", o->val_keypoints, "detections per image in validation");
  c->add_option("--checkpoint-every", o->checkpoint_every, "steps between checkpoints");
  c->add_option("--validate-every", o->validate_every, "steps between validations (0: end)");
  c->add_option("--vgg-lr-factor", o->vgg_lr_factor, "VGG learning rate / decoder learning rate");
  c->add_flag("--freeze-vgg", a->freeze_vgg, "keep the VGG streams fixed (decoders only)");
  c->add_flag("--no-detector", a->no_detector, "train the descriptor only");
  c->add_flag("--no-descriptor", a->no_descriptor, "train the detector only");
  c->add_flag("--no-cache", a->no_cache, "recompute the frozen DINOv2 every step");
  c->callback([=, &global] {
    train::TeacherOptions opt;
    ApplyTeacherConfig(a->config, opt);
    // Flags given explicitly override the config file.
    auto given = [&](const char* name) { return c->count(name) > 0; };
    if (given("--lr")) opt.lr = o->lr;
    if (given("--weight-decay")) opt.weight_decay = o->weight_decay;
    if (given("--batch")) opt.batch = o->batch;
    if (given("--epochs")) opt.epochs = o->epochs;
    if (given("--max-steps")) opt.max_steps = o->max_steps;
    if (given("--seed")) opt.seed = o->seed;
    if (given("--height")) opt.height = o->height;
    if (given("--width")) opt.width = o->width;
    if (given("--keypoints")) opt.num_keypoints = o->num_keypoints;
    if (given("--inv-temp")) opt.dual_softmax.inv_temperature = o->dual_softmax.inv_temperature;
    if (given("--detector-targets")) opt.detector_targets = o->detector_targets;
    if (given("--detector-weight")) opt.detector_weight = o->detector_weight;
    if (given("--val-keypoints")) opt.val_keypoints = o->val_keypoints;
    if (given("--checkpoint-every")) opt.checkpoint_every = o->checkpoint_every;
    if (given("--validate-every")) opt.validate_every = o->validate_every;
    if (given("--vgg-lr-factor")) opt.vgg_lr_factor = o->vgg_lr_factor;
    if (a->freeze_vgg) opt.train_vgg = false;
    if (a->no_detector) opt.train_detector = false;
    if (a->no_descriptor) opt.train_descriptor = false;
    if (a->no_cache) opt.cache_tokens = false;
    opt.out_dir = a->out;
    opt.device = global.device;
    opt.progress = !global.quiet;
    train::TeacherModels models = train::LoadTeacherModels(a->preset, opt.seed, a->descriptor, a->dinov2, a->detector);
    const auto pairs = train::TeacherPairsFromRows(ReadPairsCsv(a->pairs));
    std::vector<train::TeacherPair> val;
    if (!a->val_pairs.empty()) val = train::TeacherPairsFromRows(ReadPairsCsv(a->val_pairs));
    const train::TeacherReport r = train::TrainTeacher(models, pairs, val, opt);
    std::cout << "teacher: " << r.steps << " steps" << (r.resumed_from ? " (resumed at " + std::to_string(r.resumed_from) + ")" : "")
              << " on " << pairs.size() << " pairs at " << opt.width << "x" << opt.height << ", " << 1000 * r.seconds_per_step
              << " ms/step (batch " << opt.batch << "), data + token cache " << r.cache_seconds << " s; final loss "
              << r.final_loss << " (descriptor " << r.final_descriptor_loss << ", detector " << r.final_detector_loss << ")\n";
    if (r.after.pairs > 0) {
      const bool b = r.before.pairs > 0;
      std::cout << "  validation on " << r.after.pairs << " held-out pairs (" << opt.val_keypoints << " detections/image, "
                << opt.val_threshold_px << " px)" << (b ? ": before -> after" : "") << "\n";
      PrintMetricsRow("MNN match precision", r.before.precision, r.after.precision, b);
      PrintMetricsRow("correct matches / pair", r.before.correct, r.after.correct, b);
      PrintMetricsRow("detector repeatability", r.before.repeatability, r.after.repeatability, b);
      PrintMetricsRow("Shi-Tomasi repeatability", r.before.corner_repeatability, r.after.corner_repeatability, b);
    }
    std::cout << "  descriptor: " << r.descriptor_checkpoint << "\n  detector:   " << r.detector_checkpoint << "\n";
  });
}

}  // namespace rim
