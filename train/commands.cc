#include "train/commands.h"

#include <CLI/CLI.hpp>
#include <spdlog/spdlog.h>
#include <torch/csrc/autograd/profiler_legacy.h>
#include <torch/torch.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <map>
#include <nlohmann/json.hpp>
#include <set>

#include "data/core/check.h"
#include "data/core/fs.h"
#include "data/core/lock.h"
#include "data/core/run_manifest.h"
#include "data/core/progress.h"
#include "data/db/database.h"
#include "data/db/queries.h"
#include "infer/bench/bench.h"
#include "infer/core/device.h"
#include "infer/core/precision.h"
#include "losses/metric_losses.h"
#include "infer/nets/dedode_config.h"
#include "infer/nets/encode.h"
#include "mining/hard_negatives.h"
#include "train/config_flags.h"
#include "train/distributed.h"
#include "train/distill.h"
#include "train/retriever.h"

namespace rim {
namespace fs = std::filesystem;
namespace {

// Options common to the training subcommands: a JSON config file whose keys are the option names
// below, overridden by flags given on the command line.
struct TrainArgs {
  std::string config, weights, model = "", out, queries, positives, val_queries, val_db;
  std::string device;
  bool no_cache = false;
  bool overwrite = false;  // --overwrite: start over instead of resuming (run.json)
};

struct DistillArgs {
  std::string teacher, teacher_dinov2, teacher_preset, student, student_preset;
  std::vector<std::string> dbs, queries;
  int neighbours = 2, ref_pairs = 16;
  uint64_t init_seed = 0;
  bool fp32_cache = false;
};

using train::Flag;
using train::FromJson;

// The JSON keys a command reads: those of every trainer's options, then the stage's own. A key
// another stage reads (e.g. "margin" in a Stage-1 config) is refused as unknown, and so are
// "freeze" / "freeze_blocks" for distillation, which trains only the student decoder.
std::set<std::string> KnownConfigKeys(const train::TrainOptions& o) {
  std::set<std::string> known = {"lr",
                                 "weight_decay",
                                 "batch",
                                 "epochs",
                                 "accumulate",
                                 "linear_schedule",
                                 "end_factor",
                                 "seed",
                                 "height",
                                 "width",
                                 "freeze",
                                 "freeze_blocks",
                                 "cache_tokens",
                                 "checkpoint_every",
                                 "validate_every",
                                 "max_steps",
                                 "precision"};
  if (dynamic_cast<const train::Stage1Options*>(&o))
    known.insert({"places_per_batch", "images_per_place", "lambda_d"});
  if (dynamic_cast<const train::Stage2Options*>(&o)) known.insert({"margin", "oversample"});
  if (dynamic_cast<const train::DistillOptions*>(&o)) {
    known.erase("freeze");
    known.erase("freeze_blocks");
    known.insert({"lambda_mse", "lambda_cos", "lambda_sgn", "hard_fraction", "hard_weight",
                  "cache_half", "val_batch", "val_stride", "val_agree_px", "val_ransac_px",
                  "select_metric"});
  }
  return known;
}

void ApplyConfig(const std::string& path, train::TrainOptions& o) {
  train::ApplyJsonConfig(path, KnownConfigKeys(o), [&](const nlohmann::json& j) {
    // The networks here take square inputs (width = height, set by "height" or --size).
    RIM_CHECK(!j.contains("width") || (j.contains("height") && j.at("width") == j.at("height")))
        << path << ": \"width\" " << j.at("width").dump()
        << " differs from \"height\"; inputs are square here: set \"height\" (or --size) alone";
    train::TrainOptionsFromJson(j, o);
    if (auto* s1 = dynamic_cast<train::Stage1Options*>(&o)) {
      FromJson(j, "places_per_batch", s1->places_per_batch);
      FromJson(j, "images_per_place", s1->images_per_place);
      FromJson(j, "lambda_d", s1->lambda_d);
    }
    if (auto* s2 = dynamic_cast<train::Stage2Options*>(&o)) {
      FromJson(j, "margin", s2->margin);
      FromJson(j, "oversample", s2->oversample);
    }
    if (auto* d = dynamic_cast<train::DistillOptions*>(&o)) {
      FromJson(j, "lambda_mse", d->loss.lambda_mse);
      FromJson(j, "lambda_cos", d->loss.lambda_cos);
      FromJson(j, "lambda_sgn", d->loss.lambda_sgn);
      FromJson(j, "hard_fraction", d->loss.hard_fraction);
      FromJson(j, "hard_weight", d->loss.hard_weight);
      FromJson(j, "cache_half", d->cache_half);
      FromJson(j, "val_batch", d->val_batch);
      FromJson(j, "val_stride", d->val_stride);
      FromJson(j, "val_agree_px", d->val_agree_px);
      FromJson(j, "val_ransac_px", d->val_ransac_px);
      FromJson(j, "select_metric", d->select_metric);
    }
  });
}

// Flags for the options, applied after the config file: a flag given explicitly wins.
using Override = train::OptionOverride<train::TrainOptions>;

// `distill`: --freeze / --freeze-blocks are refused (distillation trains only the student decoder;
// the retriever, VGG stream and detector stay frozen, Eq. 7 of the paper).
void AddOptionFlags(CLI::App* c, std::vector<Override>& ov, bool distill = false) {
  using O = train::TrainOptions;
  Flag<double>(
      c, ov, "--lr", [](O& o) -> double& { return o.lr; }, "AdamW learning rate");
  Flag<double>(
      c, ov, "--weight-decay", [](O& o) -> double& { return o.weight_decay; },
      "AdamW weight decay");
  Flag<int>(
      c, ov, "--batch", [](O& o) -> int& { return o.batch; },
      "triplets per step (stage 2); Stage 1 and pretraining count places (--places-per-batch)");
  Flag<int>(
      c, ov, "--epochs", [](O& o) -> int& { return o.epochs; }, "epochs");
  Flag<int>(
      c, ov, "--accumulate", [](O& o) -> int& { return o.accumulate; },
      "gradient accumulation steps");
  Flag<uint64_t>(
      c, ov, "--seed", [](O& o) -> uint64_t& { return o.seed; },
      "seed of the batch order and of dropout");
  Flag<int>(
      c, ov, "--size", [](O& o) -> int& { return o.height; }, "input side (multiple of 14)");
  if (distill) {
    for (const char* flag : {"--freeze", "--freeze-blocks"}) {
      auto value = std::make_shared<std::string>();
      auto* opt =
          c->add_option(flag, *value, "refused: distillation trains only the student decoder");
      // The lambda owns `value`: CLI11 writes the parsed text into it (freed otherwise).
      ov.push_back([opt, flag, value](O&) {
        RIM_CHECK(opt->count() == 0)
            << "rim train distill: " << flag << " does not apply: distillation trains "
            << "only the student decoder (the retriever, VGG stream and detector stay "
            << "frozen, Eq. 7)";
      });
    }
  } else {
    Flag<std::string>(
        c, ov, "--freeze", [](O& o) -> std::string& { return o.freeze.kind; },
        "paper | last_blocks | all");
    Flag<int>(
        c, ov, "--freeze-blocks", [](O& o) -> int& { return o.freeze.blocks; },
        "trainable last ViT blocks (last_blocks)");
  }
  Flag<double>(
      c, ov, "--end-factor", [](O& o) -> double& { return o.end_factor; },
      "--linear-schedule: the last step's learning rate is lr * end_factor");
  Flag<int>(
      c, ov, "--checkpoint-every", [](O& o) -> int& { return o.checkpoint_every; },
      "steps between checkpoints");
  Flag<int>(
      c, ov, "--validate-every", [](O& o) -> int& { return o.validate_every; },
      "steps between validations (0: end)");
  Flag<int>(
      c, ov, "--max-steps", [](O& o) -> int& { return o.max_steps; },
      "stop after this many steps (0: all)");
  Flag<bool>(
      c, ov, "--linear-schedule", [](O& o) -> bool& { return o.linear_schedule; },
      "linear learning-rate decay (true/false)");
  Flag<std::string>(
      c, ov, "--precision", [](O& o) -> std::string& { return o.precision; },
      "training forwards: fp32 | bf16 (autocast; losses stay float32)");
}

// The process's data-parallel group, joined on first use from RANK / WORLD_SIZE / MASTER_ADDR /
// MASTER_PORT (a single process without them).
train::DataParallel& ProcessGroup() {
  static std::unique_ptr<train::DataParallel> group;
  if (!group) {
    const train::DistributedOptions o = train::DistributedOptionsFromEnvironment();
    group = std::make_unique<train::DataParallel>(o);
    if (group->active()) {
      spdlog::info("data parallel: rank {} of {} ({} at {}:{})", o.rank, o.world_size, o.backend,
                   o.master_addr, o.master_port);
    }
  }
  return *group;
}

// Config file, then explicit flags, then what every run takes from the command line.
void ResolveOptions(train::TrainOptions& opt, const TrainArgs& a, const GlobalOptions& global,
                    const std::vector<Override>& overrides) {
  ApplyConfig(a.config, opt);
  for (auto& f : overrides) f(opt);
  opt.width = opt.height;
  opt.out_dir = a.out;
  opt.device = global.device;
  opt.progress = !global.quiet;
  opt.cache_tokens = opt.cache_tokens && !a.no_cache;
  opt.parallel = &ProcessGroup();
}

train::ValidationSet MaybeValidation(const TrainArgs& a) {
  if (a.val_queries.empty() && a.val_db.empty()) return {};
  RIM_CHECK(!a.val_queries.empty() && !a.val_db.empty())
      << "--val-queries and --val-db go together";
  return train::LoadValidationSet(a.val_queries, a.val_db);
}

void CheckModelSource(const TrainArgs& a) {
  RIM_CHECK(a.weights.empty() || a.model.empty())
      << "--model " << a.model << " builds a random-init model; it does not apply with the weights "
      << a.weights;
}

nets::VprModel ModelFrom(const TrainArgs& a, c10::Device device) {
  CheckModelSource(a);
  nets::VprModel m = a.weights.empty() || fs::path(a.weights).extension() != ".safetensors"
                         ? nets::BuildVprModel(a.weights, a.model, 0)
                         : train::LoadModel(a.weights);
  m->to(device);
  return m;
}

// What a training run's manifest records of its options: the shared ones, the stage's own and the
// random-init preset.
nlohmann::json RequestOptions(const train::TrainOptions& o, const TrainArgs& a) {
  nlohmann::json j = train::TrainOptionsRequest(o);
  if (!a.model.empty()) j["model"] = a.model;
  if (auto* s1 = dynamic_cast<const train::Stage1Options*>(&o)) {
    j["places_per_batch"] = s1->places_per_batch;
    j["images_per_place"] = s1->images_per_place;
    j["lambda_d"] = s1->lambda_d;
  }
  if (auto* s2 = dynamic_cast<const train::Stage2Options*>(&o)) {
    j["margin"] = s2->margin;
    j["oversample"] = s2->oversample;
  }
  if (auto* d = dynamic_cast<const train::DistillOptions*>(&o)) {
    j["lambda_mse"] = d->loss.lambda_mse;
    j["lambda_cos"] = d->loss.lambda_cos;
    j["lambda_sgn"] = d->loss.lambda_sgn;
    j["hard_fraction"] = d->loss.hard_fraction;
    j["hard_weight"] = d->loss.hard_weight;
    j["cache_half"] = d->cache_half;
    j["val_stride"] = d->val_stride;  // validation picks student.safetensors
    j["val_agree_px"] = d->val_agree_px;
    j["val_ransac_px"] = d->val_ransac_px;
    j["select_metric"] = d->select_metric;
  }
  return j;
}

// The files a retriever stage writes into --out (what --overwrite removes).
std::vector<std::string> StageOutputs(const std::string& stage) {
  return {"last.safetensors", stage + "_log.jsonl", stage + ".safetensors"};
}

void AddOverwriteFlag(CLI::App* c, TrainArgs& a) {
  c->add_flag("--overwrite", a.overwrite,
              "start over in --out (its earlier run's checkpoint, log and model are removed); "
              "without it a run "
              "resumes only with the request it was started with (run.json)");
}

void PrintReport(const char* stage, const train::TrainReport& r) {
  std::cout << stage << ": " << r.steps << " steps"
            << (r.resumed_from ? " (resumed at " + std::to_string(r.resumed_from) + ")" : "")
            << ", final loss " << r.final_loss << ", " << r.images_per_second
            << " images/s (token cache build " << r.cache_seconds << " s)\n";
  if (!r.final_recall.empty())
    std::cout << "  validation recall (%)" << (r.initial_recall.empty() ? "" : ": before -> after")
              << "\n";
  for (int k : {1, 5, 10}) {
    for (const char* rad : {"25", "50"}) {
      for (const char* frame : {"3d", "xy"}) {
        const std::string key = "R@" + std::to_string(k) + "/" + rad + "m/" + frame;
        auto after = r.final_recall.find(key);
        if (after == r.final_recall.end()) continue;
        auto before = r.initial_recall.find(key);
        char line[128];
        if (before != r.initial_recall.end()) {
          std::snprintf(line, sizeof(line), "  %-14s %6.1f -> %6.1f\n", key.c_str(),
                        100 * before->second, 100 * after->second);
        } else {
          std::snprintf(line, sizeof(line), "  %-14s %6.1f\n", key.c_str(), 100 * after->second);
        }
        std::cout << line;
      }
    }
  }
  if (!r.checkpoint.empty()) std::cout << "  model: " << r.checkpoint << "\n";
}

struct Gallery {
  std::vector<std::string> images;
  std::vector<Eigen::Vector3d> positions;  // ECEF
};
Gallery QueryImages(const std::string& csv) {
  Gallery g;
  const std::string dir = fs::path(csv).parent_path().string();
  for (const QueryRow& q : ReadQueriesCsv(csv)) {
    RIM_CHECK(q.ecef_from_cam.has_value())
        << csv << ": query " << q.id << " has no ground-truth pose";
    g.images.push_back((fs::path(dir) / q.image).string());
    g.positions.push_back(q.ecef_from_cam->translation);
  }
  return g;
}
// The views of one or more database folders, in the order given (e.g. the reference grid, then
// the pose-near positives so that every anchor has a co-located positive).
Gallery DbImages(const std::vector<std::string>& dirs) {
  Gallery g;
  for (const auto& dir : dirs) {
    ReferenceDb db = ReferenceDb::Open(dir);
    for (const ViewRow& v : db.views()) {
      g.images.push_back(db.Path(v.image));
      g.positions.push_back(v.ecef_from_cam.translation);
    }
  }
  return g;
}

}  // namespace

// Times one Stage-1 optimiser step (multi-similarity + self-distillation, AdamW, paper freeze
// policy) with the frozen backbone's outputs cached versus recomputed every step.
void BenchStage1(const std::string& preset, int batch, int size, int runs, c10::Device device,
                 const std::string& trace, Precision precision) {
  torch::manual_seed(0);
  nets::VprModel model(nets::VprModelConfig::Preset(preset));
  nets::VprModel reference(nets::VprModelConfig::Preset(preset));
  model->to(device);
  reference->to(device);
  reference->eval();
  train::ApplyFreezePolicy(model, train::FreezePolicy{});
  std::vector<at::Tensor> params;
  for (auto& p : model->parameters()) {
    if (p.requires_grad()) params.push_back(p);
  }
  torch::optim::AdamW opt(params, torch::optim::AdamWOptions(6e-5).weight_decay(9.5e-9));
  at::Tensor images = torch::randn({batch, 3, size, size}, torch::TensorOptions().device(device));
  std::vector<int64_t> lab;
  for (int i = 0; i < batch; ++i) lab.push_back(i / 4);
  at::Tensor labels = torch::tensor(lab, torch::kLong).to(device);
  nets::BackboneOutput cached;
  {
    torch::NoGradGuard ng;
    cached = model->backbone()->forward(images);
  }
  model->train();
  // As in training: with the token cache the reference descriptors are computed once per image;
  // without it one backbone pass per step feeds both aggregators.
  at::Tensor cached_v0;
  {
    torch::NoGradGuard ng;
    cached_v0 = reference->aggregator()->forward(cached.features, cached.token);
  }
  auto step = [&](bool use_cache) {
    auto t0 = std::chrono::steady_clock::now();
    opt.zero_grad();
    at::Tensor v, v0;
    AutocastGuard autocast(precision, device);
    if (use_cache) {
      v = model->aggregator()->forward(cached.features, cached.token);
      v0 = cached_v0;
    } else {
      nets::BackboneOutput b;
      {
        torch::NoGradGuard ng;
        b = model->backbone()->forward(images);
        v0 = reference->aggregator()->forward(b.features, b.token);
      }
      v = model->aggregator()->forward(b.features, b.token);
    }
    v = v.to(torch::kFloat32);
    at::Tensor loss = losses::MultiSimilarityLossWithMiner(v, labels) +
                      losses::DescriptorSelfDistillation(v, v0, 0.5);
    loss.backward();
    opt.step();
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  };
  auto median = [&](bool use_cache, int n) {
    step(use_cache);  // warm-up
    std::vector<double> t;
    for (int i = 0; i < n; ++i) t.push_back(step(use_cache));
    std::sort(t.begin(), t.end());
    return t[t.size() / 2];
  };
  std::cout << RuntimeSummary() << "\n";
  const double cached_s = median(true, runs);
  std::cout << "stage1 step, " << preset << ", batch " << batch << " at " << size << "x" << size
            << ", " << PrecisionName(precision) << ": cached tokens " << 1000 * cached_s
            << " ms (median of " << runs << ")" << std::endl;
  if (!trace.empty()) {
    // One more cached step under the autograd profiler (chrome://tracing / Perfetto format).
    {
      torch::autograd::profiler::RecordProfile guard(trace);
      step(true);
    }
    std::cout << "trace of one cached step: " << trace << std::endl;
  }
  const double full_s = median(false, std::max(1, runs / 5));
  std::cout << "stage1 step, backbone recomputed: " << 1000 * full_s << " ms; speed-up "
            << full_s / cached_s << "x; peak RSS " << bench::PeakRssBytes() / (1024.0 * 1024.0)
            << " MiB\n";
}

void AddTrainCommands(CLI::App& app, const GlobalOptions& global) {
  auto* train_cmd = app.add_subcommand(
      "train",
      "retriever adaptation (stage1, stage2, bench), local-decoder distillation (distill)");
  train_cmd->require_subcommand(1);
  {
    auto* c = train_cmd->add_subcommand(
        "bench", "time a Stage-1 step with cached vs recomputed backbone tokens");
    auto preset = std::make_shared<std::string>("paper");
    auto batch = std::make_shared<int>(32), size = std::make_shared<int>(322),
         runs = std::make_shared<int>(5);
    c->add_option("--model", *preset, "model preset")->capture_default_str();
    c->add_option("--batch", *batch, "images per step")->capture_default_str();
    c->add_option("--size", *size, "input side")->capture_default_str();
    c->add_option("--runs", *runs, "timed cached steps (recomputed: runs / 5)")
        ->capture_default_str();
    auto trace = std::make_shared<std::string>();
    c->add_option("--trace", *trace, "write a Chrome trace of one cached step to this file");
    auto precision = std::make_shared<std::string>("fp32");
    c->add_option("--precision", *precision, "fp32 or bf16 (autocast)")->capture_default_str();
    c->callback([=, &global] {
      BenchStage1(*preset, *batch, *size, *runs, ParseDevice(global.device), *trace,
                  ParsePrecision(*precision));
    });
  }

  // ---- rim train stage1 ----
  {
    auto* c = train_cmd->add_subcommand(
        "stage1", "Stage 1: multi-similarity + self-distillation (paper Eq. 3)");
    auto a = std::make_shared<TrainArgs>();
    auto o = std::make_shared<train::Stage1Options>();
    auto overrides = std::make_shared<std::vector<Override>>();
    c->add_option("--config", a->config, "JSON config (option names as keys)");
    c->add_option("--weights", a->weights, "start model: dino_salad.ckpt or our .safetensors");
    c->add_option("--model", a->model, "preset when no weights are given (tiny, paper)");
    c->add_option("--queries", a->queries, "training queries.csv (real UAV anchors with poses)")
        ->required();
    c->add_option("--positives", a->positives, "database of pose-near positives (rim positives)")
        ->required();
    c->add_option("--val-queries", a->val_queries, "held-out queries.csv for Recall@K");
    c->add_option("--val-db", a->val_db, "reference database of the held-out area");
    c->add_option("--out", a->out, "output folder (checkpoints, logs, stage1.safetensors)")
        ->required();
    AddOptionFlags(c, *overrides);
    c->add_option("--places-per-batch", o->places_per_batch,
                  "places per step (paper: 32; SALAD's batch counts places)");
    c->add_option("--images-per-place", o->images_per_place, "anchor + positives per place");
    c->add_option("--lambda-d", o->lambda_d, "self-distillation weight");
    c->add_flag("--no-cache", a->no_cache, "recompute the frozen backbone every step");
    AddOverwriteFlag(c, *a);
    c->callback([=, &global] {
      train::Stage1Options opt;
      ResolveOptions(opt, *a, global, *overrides);
      if (c->count("--images-per-place")) opt.images_per_place = o->images_per_place;
      if (c->count("--places-per-batch")) opt.places_per_batch = o->places_per_batch;
      if (c->count("--lambda-d")) opt.lambda_d = o->lambda_d;
      CheckModelSource(*a);
      opt.Check();  // before anything is written into --out
      const OutputLock lock =
          train::StartRun(a->out, "rim train stage1", RequestOptions(opt, *a),
                          {{"--weights", InputFingerprint(a->weights)},
                           {"--queries", InputFingerprint(a->queries)},
                           {"--positives", InputFingerprint(a->positives)}},
                          a->overwrite, StageOutputs(opt.stage), ProcessGroup().is_main());
      ProcessGroup().Barrier();  // every rank resumes what rank 0 kept
      const c10::Device device = ParseDevice(global.device);
      nets::VprModel model = ModelFrom(*a, device);
      auto places = train::LoadPlaces(a->queries, a->positives);
      train::TokenCache cache(model->backbone(), opt.height, opt.width, device);
      auto r = train::TrainStage1(model, places, MaybeValidation(*a), opt, &cache);
      PrintReport("stage1", r);
    });
  }

  // ---- rim train pretrain ----
  {
    auto* c = train_cmd->add_subcommand(
        "pretrain",
        "place pretraining on rendered references (backbone trainable, no self-distillation)");
    auto a = std::make_shared<TrainArgs>();
    auto dbs = std::make_shared<std::vector<std::string>>();
    auto cell = std::make_shared<double>(0.0);
    auto o = std::make_shared<train::Stage1Options>();
    auto overrides = std::make_shared<std::vector<Override>>();
    c->add_option("--config", a->config, "JSON config (option names as keys)");
    c->add_option("--weights", a->weights, "start model: dino_salad.ckpt or our .safetensors");
    c->add_option("--model", a->model, "preset when no weights are given (tiny, paper)");
    c->add_option("--db", *dbs, "reference database(s): views at one grid position form a place")
        ->required();
    c->add_option("--cell", *cell,
                  "group views by ENU cells of this size in metres instead of grid indices");
    c->add_option("--val-queries", a->val_queries, "held-out queries.csv for Recall@K");
    c->add_option("--val-db", a->val_db, "reference database of the held-out area");
    c->add_option("--out", a->out, "output folder (checkpoints, logs, pretrain.safetensors)")
        ->required();
    AddOptionFlags(c, *overrides);
    c->add_option("--places-per-batch", o->places_per_batch, "places per step");
    c->add_option("--images-per-place", o->images_per_place, "views per place in a batch");
    AddOverwriteFlag(c, *a);
    c->callback([=, &global] {
      train::Stage1Options opt;
      opt.stage = "pretrain";
      opt.freeze.kind = "all";
      opt.lambda_d = 0;
      opt.lr = 1e-4;
      opt.epochs = 4;
      ResolveOptions(opt, *a, global, *overrides);
      if (c->count("--images-per-place")) opt.images_per_place = o->images_per_place;
      if (c->count("--places-per-batch")) opt.places_per_batch = o->places_per_batch;
      CheckModelSource(*a);
      opt.Check();  // before anything is written into --out
      nlohmann::json request = RequestOptions(opt, *a);
      request["cell"] = *cell;
      const OutputLock lock = train::StartRun(
          a->out, "rim train pretrain", request,
          {{"--weights", InputFingerprint(a->weights)}, {"--db", train::InputFingerprints(*dbs)}},
          a->overwrite, StageOutputs(opt.stage), ProcessGroup().is_main());
      ProcessGroup().Barrier();
      const c10::Device device = ParseDevice(global.device);
      nets::VprModel model = ModelFrom(*a, device);
      std::vector<train::Place> places;
      for (const auto& db : *dbs) {
        auto p = train::PlacesFromDatabase(db, *cell);
        places.insert(places.end(), p.begin(), p.end());
      }
      spdlog::info("pretrain: {} places from {} database(s)", places.size(), dbs->size());
      train::TokenCache cache(model->backbone(), opt.height, opt.width, device);
      auto r = train::TrainStage1(model, places, MaybeValidation(*a), opt, &cache);
      PrintReport("pretrain", r);
    });
  }

  // ---- rim mine ----
  {
    auto* c = app.add_subcommand(
        "mine", "one-shot hard-negative mining with the Stage-1 model (Algorithm A.1)");
    auto weights = std::make_shared<std::string>(), queries = std::make_shared<std::string>();
    auto gallery = std::make_shared<std::vector<std::string>>();
    auto out = std::make_shared<std::string>();
    auto o = std::make_shared<mining::MiningOptions>();
    auto size = std::make_shared<int>(322);
    c->add_option("--weights", *weights, "Stage-1 model (.safetensors)")->required();
    c->add_option("--queries", *queries, "anchors: training queries.csv with poses")->required();
    c->add_option("--gallery", *gallery,
                  "training database folder(s): the reference grid, then pose-near positives")
        ->required();
    c->add_option("--out", *out, "triplet file (.csv); a summary .json is written beside it")
        ->required();
    c->add_option("--top-m", o->top_m, "Top-M neighbours per anchor")->capture_default_str();
    c->add_option("--tau-d", o->tau_d, "negatives are farther than this (m)")
        ->capture_default_str();
    c->add_option("--tau-s", o->tau_s, "negatives are more similar than this (cosine)")
        ->capture_default_str();
    c->add_option("--size", *size, "input side (multiple of 14)")->capture_default_str();
    auto allow_empty = std::make_shared<bool>(false);
    c->add_flag("--allow-empty", *allow_empty,
                "no triplet is not an error (an empty triplet file is written)");
    c->callback([=, &global] {
      RIM_CHECK(*size >= 14 && *size % 14 == 0)
          << "rim mine: --size must be a positive multiple of 14, got " << *size;
      const c10::Device device = ParseDevice(global.device);
      nets::VprModel model = train::LoadModel(*weights);
      model->to(device);
      Gallery a = QueryImages(*queries), g = DbImages(*gallery);
      const OutputLock lock = OutputLock::File(*out, "rim mine");  // the triplets and their summary
      train::TokenCache cache(model->backbone(), *size, *size, device);
      at::Tensor va = train::EncodeImages(model, a.images, *size, *size, 8, &cache, !global.quiet);
      at::Tensor vg = train::EncodeImages(model, g.images, *size, *size, 8, &cache, !global.quiet);
      ProgressBar bar("mining", int64_t(a.images.size()), !global.quiet);
      auto report =
          mining::MineHardNegatives(va, a.positions, vg, g.positions, *o,
                                    [&](int64_t done, int64_t) { bar.Update(done - bar.count()); });
      bar.Finish();
      RIM_CHECK(!report.triplets.empty() || *allow_empty)
          << "rim mine: no triplet: none of the " << report.anchors
          << " anchors has a view more similar than --tau-s " << o->tau_s
          << " farther than --tau-d " << o->tau_d << " m (" << report.anchors_without_positive
          << " without a co-located positive); nothing written to '" << *out
          << "' (--allow-empty writes the empty file; Stage 2 needs triplets)";
      if (fs::path(*out).has_parent_path()) fs::create_directories(fs::path(*out).parent_path());
      mining::WriteTripletsCsv(*out, report, a.images, g.images);
      nlohmann::json summary = {{"anchors", report.anchors},
                                {"anchors_with_negatives", report.anchors_with_negatives},
                                {"anchors_without_positive", report.anchors_without_positive},
                                {"triplets", report.triplets.size()},
                                {"top_m", o->top_m},
                                {"tau_d", o->tau_d},
                                {"tau_s", o->tau_s},
                                {"seconds", report.seconds}};
      // The distributions that choose tau_d, tau_s and M (issue 16): how far and how similar the
      // mined negatives are, against the positives they are paired with, and triplets per anchor.
      std::map<std::string, std::vector<double>> dists;
      std::map<int64_t, double> per_anchor;
      for (const mining::Triplet& t : report.triplets) {
        dists["negative_distance_m"].push_back(t.dist_negative);
        dists["negative_cosine"].push_back(t.cos_negative);
        dists["positive_distance_m"].push_back(t.dist_positive);
        dists["positive_cosine"].push_back(t.cos_positive);
        per_anchor[t.anchor] += 1;
      }
      for (const auto& [anchor_index, n] : per_anchor) dists["triplets_per_anchor"].push_back(n);
      nlohmann::json quantiles = nlohmann::json::object();
      for (auto& [name, v] : dists) {
        std::sort(v.begin(), v.end());
        auto q = [&v](double f) { return v[size_t(std::lround(f * double(v.size() - 1)))]; };
        quantiles[name] = {{"min", v.front()},
                           {"p10", q(0.1)},
                           {"median", q(0.5)},
                           {"p90", q(0.9)},
                           {"max", v.back()}};
      }
      summary["quantiles"] = quantiles;
      WriteFileAtomic(fs::path(*out).replace_extension(".json").string(), summary.dump(2) + "\n");
      std::cout << "mined " << report.triplets.size()
                << " triplets: " << report.anchors_with_negatives << " of " << report.anchors
                << " anchors have a visually similar view farther than " << o->tau_d << " m ("
                << report.anchors_without_positive << " without a co-located positive) -> " << *out
                << "\n";
      for (const auto& [name, q] : quantiles.items()) {
        std::cout << "  " << name << ": min " << q["min"].get<double>() << ", p10 "
                  << q["p10"].get<double>() << ", median " << q["median"].get<double>() << ", p90 "
                  << q["p90"].get<double>() << ", max " << q["max"].get<double>() << "\n";
      }
    });
  }

  // ---- rim train stage2 ----
  {
    auto* c =
        train_cmd->add_subcommand("stage2", "Stage 2: triplet refinement on mined hard negatives");
    auto a = std::make_shared<TrainArgs>();
    auto o = std::make_shared<train::Stage2Options>();
    auto overrides = std::make_shared<std::vector<Override>>();
    auto triplets = std::make_shared<std::string>();
    auto gallery = std::make_shared<std::vector<std::string>>();
    c->add_option("--config", a->config, "JSON config (option names as keys)");
    c->add_option("--weights", a->weights, "Stage-1 model (.safetensors)")->required();
    c->add_option("--triplets", *triplets, "triplet file from rim mine")->required();
    c->add_option("--queries", a->queries, "the queries.csv given to rim mine")->required();
    c->add_option("--gallery", *gallery, "the database folder(s) given to rim mine, same order")
        ->required();
    c->add_option("--val-queries", a->val_queries, "held-out queries.csv for Recall@K");
    c->add_option("--val-db", a->val_db, "reference database of the held-out area");
    c->add_option("--out", a->out, "output folder")->required();
    AddOptionFlags(c, *overrides);
    c->add_option("--margin", o->margin, "triplet margin");
    c->add_option("--oversample", o->oversample, "passes over the triplet pool per epoch");
    c->add_flag("--no-cache", a->no_cache, "recompute the frozen backbone every step");
    AddOverwriteFlag(c, *a);
    c->callback([=, &global] {
      train::Stage2Options opt;
      ResolveOptions(opt, *a, global, *overrides);
      if (c->count("--margin")) opt.margin = o->margin;
      if (c->count("--oversample")) opt.oversample = o->oversample;
      CheckModelSource(*a);
      opt.Check();  // before anything is written into --out
      const OutputLock lock =
          train::StartRun(a->out, "rim train stage2", RequestOptions(opt, *a),
                          {{"--weights", InputFingerprint(a->weights)},
                           {"--triplets", InputFingerprint(*triplets)},
                           {"--queries", InputFingerprint(a->queries)},
                           {"--gallery", train::InputFingerprints(*gallery)}},
                          a->overwrite, StageOutputs("stage2"), ProcessGroup().is_main());
      ProcessGroup().Barrier();
      const c10::Device device = ParseDevice(global.device);
      nets::VprModel model = ModelFrom(*a, device);
      Gallery q = QueryImages(a->queries), g = DbImages(*gallery);
      std::vector<train::TripletImages> t;
      for (const auto& row : mining::ReadTripletsCsv(*triplets)) {
        RIM_CHECK(size_t(row.anchor) < q.images.size() && size_t(row.positive) < g.images.size() &&
                  size_t(row.negative) < g.images.size())
            << *triplets
            << ": triplet indices do not fit --queries/--gallery (was it mined on them?)";
        t.push_back({q.images[size_t(row.anchor)], g.images[size_t(row.positive)],
                     g.images[size_t(row.negative)]});
      }
      train::TokenCache cache(model->backbone(), opt.height, opt.width, device);
      auto r = train::TrainStage2(model, t, MaybeValidation(*a), opt, &cache);
      PrintReport("stage2", r);
    });
  }

  // ---- rim train distill ----
  {
    auto* c = train_cmd->add_subcommand("distill",
                                        "local-decoder distillation from DeDoDe-G (paper Eq. 7-9)");
    auto a = std::make_shared<TrainArgs>();
    auto overrides = std::make_shared<std::vector<Override>>();
    auto d = std::make_shared<DistillArgs>();
    c->add_option("--config", a->config, "JSON config (option names as keys)");
    c->add_option("--retriever", a->weights,
                  "adapted retriever: Stage-2 .safetensors or dino_salad.ckpt");
    c->add_option("--model", a->model,
                  "retriever preset when no --retriever is given (tiny, paper; random init)");
    c->add_option("--teacher", d->teacher,
                  "DeDoDe-G descriptor: dedode_descriptor_G.pth or our .safetensors");
    c->add_option("--teacher-dinov2", d->teacher_dinov2,
                  "the teacher's DINOv2: dinov2_vitl14_pretrain.pth");
    c->add_option("--teacher-config", d->teacher_preset,
                  "random-init teacher instead of files: tiny | paper");
    c->add_option("--student", d->student, "start from this student checkpoint (.safetensors)");
    c->add_option("--student-config", d->student_preset,
                  "fresh student layout: paper | tiny (default: as the teacher)");
    c->add_option("--db", d->dbs, "training reference database folder(s)")->required();
    c->add_option("--queries", d->queries, "training query set(s) (queries.csv)");
    c->add_option("--val-queries", a->val_queries, "validation queries.csv (UAV-reference pairs)");
    c->add_option("--val-db", a->val_db, "validation reference database (default: the first --db)");
    c->add_option("--val-neighbours", d->neighbours, "nearest reference views per validation query")
        ->capture_default_str();
    c->add_option("--val-ref-pairs", d->ref_pairs, "reference-reference validation pairs")
        ->capture_default_str();
    c->add_option("--out", a->out,
                  "output folder (last.safetensors, student.safetensors, distill_log.jsonl)")
        ->required();
    c->add_option("--seed-init", d->init_seed, "seed of random initialisations")
        ->capture_default_str();
    AddOptionFlags(c, *overrides, /*distill=*/true);
    c->add_flag("--no-cache", a->no_cache, "recompute both ViTs every step (no token caches)");
    c->add_flag("--fp32-cache", d->fp32_cache, "float32 token caches (default float16)");
    AddOverwriteFlag(c, *a);
    c->callback([=, &global] {
      train::DistillOptions opt;
      ResolveOptions(opt, *a, global, *overrides);
      if (d->fp32_cache) opt.cache_half = false;
      const c10::Device device = ParseDevice(global.device);
      RIM_CHECK(!d->teacher.empty() || !d->teacher_preset.empty())
          << "rim train distill: give --teacher (and --teacher-dinov2) or --teacher-config "
             "tiny|paper";
      RIM_CHECK(d->teacher.empty() || d->teacher_preset.empty())
          << "--teacher and --teacher-config exclude each other";
      RIM_CHECK(d->teacher_dinov2.empty() || !d->teacher.empty())
          << "rim train distill: --teacher-dinov2 is the DINOv2 of --teacher; it does not apply "
             "with --teacher-config";
      RIM_CHECK(d->student.empty() || d->student_preset.empty())
          << "rim train distill: --student starts from a checkpoint; --student-config (a fresh "
             "layout) does not apply";
      CheckModelSource(*a);
      opt.Check();  // before anything is written into --out
      nlohmann::json request = RequestOptions(opt, *a);
      for (const auto& [k, v] : std::map<std::string, std::string>{
               {"teacher_config", d->teacher_preset}, {"student_config", d->student_preset}})
        if (!v.empty()) request[k] = v;
      request["seed_init"] = d->init_seed;
      request["val_neighbours"] = d->neighbours;
      request["val_ref_pairs"] = d->ref_pairs;
      const OutputLock lock =
          train::StartRun(a->out, "rim train distill", request,
                          {{"--retriever", InputFingerprint(a->weights)},
                           {"--teacher", InputFingerprint(d->teacher)},
                           {"--teacher-dinov2", InputFingerprint(d->teacher_dinov2)},
                           {"--student", InputFingerprint(d->student)},
                           {"--db", train::InputFingerprints(d->dbs)},
                           {"--queries", train::InputFingerprints(d->queries)},
                           {"--val-queries", InputFingerprint(a->val_queries)},
                           {"--val-db", InputFingerprint(a->val_db)}},
                          a->overwrite,
                          {"last.safetensors", "distill_log.jsonl", "student.safetensors",
                           "student_last.safetensors"},
                          ProcessGroup().is_main());
      ProcessGroup().Barrier();
      train::DistillTeacher teacher =
          d->teacher.empty() ? train::MakeDistillTeacher(d->teacher_preset, d->init_seed)
                             : train::LoadDistillTeacher(d->teacher, d->teacher_dinov2);
      nets::VprModel retriever = ModelFrom(*a, device);
      nets::RimStudent student{nullptr};
      if (!d->student.empty()) {
        student = nets::LoadRimStudent(d->student);
      } else {
        std::string preset = d->student_preset;
        if (preset.empty()) preset = teacher.vit->config().embed_dim >= 768 ? "paper" : "tiny";
        student = train::MakeDistillStudent(preset, retriever, teacher, d->init_seed);
      }
      auto images = train::DistillTrainingImages(d->dbs, d->queries);
      std::vector<train::DistillPair> pairs;
      if (!a->val_queries.empty() || !a->val_db.empty() || d->ref_pairs > 0) {
        pairs = train::MakeValidationPairs(a->val_queries,
                                           a->val_db.empty() ? d->dbs.front() : a->val_db,
                                           d->neighbours, d->ref_pairs);
      }
      auto r = train::TrainDistill(retriever, student, teacher, images, pairs, opt);
      std::cout << "distill: " << r.steps << " steps"
                << (r.resumed_from ? " (resumed at " + std::to_string(r.resumed_from) + ")" : "")
                << ", final loss " << r.final_loss << ", " << r.images_per_second
                << " images/s (token caches "
                << (opt.cache_tokens ? std::to_string(r.cache_seconds) + " s" : std::string("off"))
                << "), peak RSS " << bench::PeakRssBytes() / (1024.0 * 1024.0) << " MiB\n";
      if (r.half_error.images > 0) {
        std::cout << "  float16 caches (" << r.half_error.images
                  << " images): token rel. error teacher " << r.half_error.teacher_token_rel
                  << ", student " << r.half_error.student_token_rel
                  << "; map cosine fp16 vs fp32 teacher mean " << r.half_error.teacher_map_cos_mean
                  << " min " << r.half_error.teacher_map_cos_min << ", student mean "
                  << r.half_error.student_map_cos_mean << " min "
                  << r.half_error.student_map_cos_min << "\n";
      }
      if (!pairs.empty()) {
        auto line = [](const char* what, const train::DistillMetrics& m) {
          char buf[256];
          std::snprintf(buf, sizeof(buf),
                        "  %-8s cosine %.4f  agreement %.4f (exact %.4f)  inliers student %.1f / "
                        "teacher %.1f  (MNN %.1f / %.1f, %lld pairs)\n",
                        what, m.cosine, m.agreement, m.exact_agreement, m.student_inliers,
                        m.teacher_inliers, m.student_matches, m.teacher_matches,
                        static_cast<long long>(m.pairs));
          std::cout << buf;
        };
        line("initial", r.initial);
        line("final", r.final_metrics);
        std::cout << "  best (step " << r.best_step << "): cosine " << r.best.cosine
                  << ", agreement " << r.best.agreement << "\n";
      }
      if (!r.best_checkpoint.empty())
        std::cout << "  student: " << r.best_checkpoint << " (last: " << r.last_checkpoint << ")\n";
    });
  }
}

}  // namespace rim
