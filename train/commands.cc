#include "train/commands.h"

#include <CLI/CLI.hpp>
#include <spdlog/spdlog.h>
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
#include "data/core/cli_checks.h"
#include "data/core/cli_options.h"
#include "data/core/fs.h"
#include "data/core/lock.h"
#include "data/core/run_manifest.h"
#include "data/core/progress.h"
#include "data/db/database.h"
#include "data/db/queries.h"
#include "infer/core/memory.h"
#include "infer/core/cli.h"
#include "infer/core/device.h"
#include "infer/core/precision.h"
#include "losses/metric_losses.h"
#include "infer/nets/dedode_config.h"
#include "infer/nets/encode.h"
#include "mining/gallery.h"
#include "mining/hard_negatives.h"
#include "train/config_flags.h"
#include "train/distributed.h"
#include "train/distill.h"
#include "train/dropout.h"
#include "train/retriever.h"

namespace rim {
namespace fs = std::filesystem;
namespace {

// What a training command reads besides the trainer's options (those live in an OptionSet).
struct TrainArgs {
  std::string config, weights, model, out, queries, positives, val_queries, val_db;
  bool overwrite = false;  // --overwrite: start over instead of resuming (run.json)
  // --dropout: SALAD's dropout in the aggregator MLPs while training (negative: the start model's
  // own, 0.3 for a new model); recorded in the manifest and in the trained model's config.
  double dropout = -1;
};

struct DistillArgs {
  std::string teacher, teacher_dinov2, teacher_preset, student, student_preset;
  std::vector<std::string> dbs, queries;
  int neighbours = 2, ref_pairs = 16;
  uint64_t init_seed = 0;
};

template <typename O>
using OptionSet = train::OptionSet<O>;

// ---- option groups (each option registered once: flag, config key, manifest) ----

// The options every trainer here shares (TrainOptions), each under one name: the config key and,
// dashed, the flag. The networks take square inputs: "size" (--size, and the key "height" that
// configs have used) sets both sides, and a config's "width" must equal its height.
template <typename O>
void AddTrainOptions(OptionSet<O>& s) {
  using T = train::TrainOptions;
  auto linear = [](const O& o) { return o.linear_schedule; };
  s.Add("lr", &T::lr, "AdamW learning rate");
  s.Add("weight_decay", &T::weight_decay, "AdamW weight decay");
  s.Add("batch", &T::batch,
        "triplets per step (stage 2); Stage 1 and pretraining count places (--places-per-batch)");
  s.Add("epochs", &T::epochs, "epochs");
  s.Add("accumulate", &T::accumulate, "gradient accumulation steps");
  s.Add("linear_schedule", &T::linear_schedule, "linear learning-rate decay (true/false)");
  s.Add("end_factor", &T::end_factor,
        "--linear-schedule: the last step's learning rate is lr * end_factor")
      .RecordIf(linear);
  s.Add("seed", &T::seed, SeedHelp("the batch order and of dropout").c_str()).Check(SeedRange());
  s.Add("size", &T::height, "input side (multiple of 14)").KeyAlias("height");
  s.Add("width", &T::width).NotRecorded();  // a config key only: must equal the height
  s.AddEnum("freeze", &T::freeze, &train::FreezePolicy::kind, train::FreezeKindChoices(),
            "paper | last_blocks | all");
  s.Add("freeze_blocks", &T::freeze, &train::FreezePolicy::blocks,
        "trainable last ViT blocks (last_blocks)");
  s.AddSwitchOff("cache_tokens", &T::cache_tokens, "recompute the frozen backbone every step")
      .Alias("--no-cache")
      .NotRecorded();
  s.Add("checkpoint_every", &T::checkpoint_every, "steps between checkpoints").NotRecorded();
  s.Add("validate_every", &T::validate_every, "steps between validations (0: end)").NotRecorded();
  // The step count matters only under a linear schedule (every step's learning rate depends on
  // the total); otherwise a resume may change it.
  s.Add("max_steps", &T::max_steps, "stop after this many steps (0: all)").RecordIf(linear);
  s.AddEnum("precision", &T::precision, PrecisionChoices(),
            "training forwards: fp32 | bf16 (autocast; losses stay float32)");
  s.CheckFile([](const std::string& path, const nlohmann::json& j) {
    const char* side = j.contains("size") ? "size" : "height";
    RIM_CHECK(!j.contains("width") || (j.contains(side) && j.at("width") == j.at(side)))
        << path << ": \"width\" " << j.at("width").dump() << " differs from \"" << side
        << "\"; inputs are square here: set \"" << side << "\" (or --size) alone";
  });
}

// Stage 1 and pretraining batches count places (SALAD's data module).
void AddPlaceOptions(OptionSet<train::Stage1Options>& s, const char* per_place_help) {
  using S = train::Stage1Options;
  s.Add("places_per_batch", &S::places_per_batch,
        "places per step (paper: 32; SALAD's batch counts places)");
  s.Add("images_per_place", &S::images_per_place, per_place_help);
}

void AddStage2Options(OptionSet<train::Stage2Options>& s) {
  using S = train::Stage2Options;
  s.Add("margin", &S::margin, "triplet margin");
  s.Add("oversample", &S::oversample, "passes over the triplet pool per epoch");
}

// Distillation trains only the student decoder (the retriever, VGG stream and detector stay
// frozen, Eq. 7): no freeze policy. The loss weights and the validation are config keys.
void AddDistillOptions(OptionSet<train::DistillOptions>& s) {
  using D = train::DistillOptions;
  using L = losses::LocalDistillOptions;
  const char* why =
      "rim train distill trains only the student decoder (the retriever, VGG stream and "
      "detector stay frozen, Eq. 7)";
  s.Refuse("freeze", why).Refuse("freeze_blocks", why);
  s.Add("lambda_mse", &D::loss, &L::lambda_mse);
  s.Add("lambda_cos", &D::loss, &L::lambda_cos);
  s.Add("lambda_sgn", &D::loss, &L::lambda_sgn);
  s.Add("hard_fraction", &D::loss, &L::hard_fraction);
  s.Add("hard_weight", &D::loss, &L::hard_weight);
  s.AddSwitchOff("cache_half", &D::cache_half, "float32 token caches (default float16)")
      .Alias("--fp32-cache");
  s.Add("val_batch", &D::val_batch).NotRecorded();
  // The validation picks student.safetensors, so what it measures is part of the request.
  s.Add("val_stride", &D::val_stride);
  s.Add("val_agree_px", &D::val_agree_px);
  s.Add("val_ransac_px", &D::val_ransac_px);
  s.AddEnum("select_metric", &D::select_metric, train::SelectMetricChoices(), nullptr);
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

void CheckModelSource(const TrainArgs& a) {
  RIM_CHECK(a.weights.empty() || a.model.empty())
      << "--model " << a.model << " builds a random-init model; it does not apply with the weights "
      << a.weights;
  if (!(a.dropout < 0)) train::CheckAggregatorDropout(a.dropout);  // -1: not given
}

// The config file, then the flags given explicitly, then what every run takes from the command
// line; checked before anything is written into --out.
template <typename O>
void ResolveOptions(O& opt, const OptionSet<O>& s, const TrainArgs& a,
                    const GlobalOptions& global) {
  s.Resolve(a.config, opt);
  opt.width = opt.height;
  opt.out_dir = a.out;
  opt.device = ParseDevice(global.device);
  opt.progress = !global.quiet;
  opt.parallel = &ProcessGroup();
  CheckModelSource(a);
  opt.Check();
}

train::ValidationSet MaybeValidation(const TrainArgs& a) {
  if (a.val_queries.empty() && a.val_db.empty()) return {};
  RIM_CHECK(!a.val_queries.empty() && !a.val_db.empty())
      << "--val-queries and --val-db go together";
  return train::LoadValidationSet(a.val_queries, a.val_db);
}

// After ResolveOptions, which checked the model source.
nets::VprModel ModelFrom(const TrainArgs& a, c10::Device device) {
  nets::VprModel m = a.weights.empty() || fs::path(a.weights).extension() != ".safetensors"
                         ? nets::BuildVprModel(a.weights, a.model, 0)
                         : train::LoadModel(a.weights);
  if (a.dropout >= 0) m = train::WithAggregatorDropout(m, a.dropout);
  m->to(device);
  return m;
}

// What a training run's manifest records of its options: the recorded ones of its OptionSet and
// the random-init preset.
template <typename O>
nlohmann::json RequestOptions(const O& o, const OptionSet<O>& s, const TrainArgs& a) {
  nlohmann::json j = s.Request(o);
  if (!a.model.empty()) j["model"] = a.model;
  if (a.dropout >= 0) j["dropout"] = a.dropout;
  return j;
}

// The files a retriever stage writes into --out (what --overwrite removes).
std::vector<std::string> StageOutputs(const std::string& stage) {
  return {"last.safetensors", stage + "_log.jsonl", stage + ".safetensors"};
}

// ---- argument groups ----

// --config, --out (required) and --overwrite.
void AddRunArgs(CLI::App* c, TrainArgs& a, const char* out_help) {
  c->add_option("--config", a.config, "JSON config (option names as keys)");
  c->add_option("--out", a.out, out_help)->required();
  c->add_flag("--overwrite", a.overwrite,
              "start over in --out (its earlier run's checkpoint, log and model are removed); "
              "without it a run resumes only with the request it was started with (run.json)");
}

// The start model: trained weights or a random-init preset.
void AddStartModelArgs(CLI::App* c, TrainArgs& a) {
  c->add_option("--weights", a.weights, "start model: dino_salad.ckpt or our .safetensors");
  c->add_option("--model", a.model, "preset when no weights are given (tiny, paper)");
  c->add_option("--dropout", a.dropout,
                "dropout in SALAD's aggregator MLPs while training (default: the start model's)")
      ->check(CLI::Range(0.0, 1.0));
}

// The held-out area whose Recall@K (or matching) is reported before and after.
void AddValidationArgs(CLI::App* c, TrainArgs& a,
                       const char* queries_help = "held-out queries.csv for Recall@K",
                       const char* db_help = "reference database of the held-out area") {
  c->add_option("--val-queries", a.val_queries, queries_help);
  c->add_option("--val-db", a.val_db, db_help);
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

// ---- one function per command ----

void AddStage1Command(CLI::App* train_cmd, const GlobalOptions& global) {
  auto* c = train_cmd->add_subcommand(
      "stage1", "Stage 1: multi-similarity + self-distillation (paper Eq. 3)");
  auto a = std::make_shared<TrainArgs>();
  auto s = std::make_shared<OptionSet<train::Stage1Options>>();
  AddTrainOptions(*s);
  AddPlaceOptions(*s, "anchor + positives per place");
  s->Add("lambda_d", &train::Stage1Options::lambda_d, "self-distillation weight");
  AddRunArgs(c, *a, "output folder (checkpoints, logs, stage1.safetensors)");
  AddStartModelArgs(c, *a);
  c->add_option("--queries", a->queries, "training queries.csv (real UAV anchors with poses)")
      ->required();
  c->add_option("--positives", a->positives, "database of pose-near positives (rim positives)")
      ->required();
  AddValidationArgs(c, *a);
  s->AddFlags(c);
  c->callback([a, s, &global] {
    train::Stage1Options opt;
    ResolveOptions(opt, *s, *a, global);
    train::CheckRunPaths(
        "rim train stage1", a->out, StageOutputs(opt.stage),
        {a->config, a->weights, a->queries, a->positives, a->val_queries, a->val_db});
    const OutputLock lock =
        train::StartRun(a->out, "rim train stage1", RequestOptions(opt, *s, *a),
                        {{"--weights", InputFingerprint(a->weights)},
                         {"--queries", InputFingerprint(a->queries)},
                         {"--positives", InputFingerprint(a->positives)}},
                        a->overwrite, StageOutputs(opt.stage), ProcessGroup().is_main());
    ProcessGroup().Barrier();  // every rank resumes what rank 0 kept
    nets::VprModel model = ModelFrom(*a, opt.device);
    auto places = train::LoadPlaces(a->queries, a->positives);
    train::TokenCache cache(model->backbone(), opt.height, opt.width, opt.device);
    auto r = train::TrainStage1(model, places, MaybeValidation(*a), opt, &cache);
    PrintReport("stage1", r);
  });
}

void AddPretrainCommand(CLI::App* train_cmd, const GlobalOptions& global) {
  auto* c = train_cmd->add_subcommand(
      "pretrain",
      "place pretraining on rendered references (backbone trainable, no self-distillation)");
  auto a = std::make_shared<TrainArgs>();
  auto dbs = std::make_shared<std::vector<std::string>>();
  auto cell = std::make_shared<double>(0.0);
  auto s = std::make_shared<OptionSet<train::Stage1Options>>();
  AddTrainOptions(*s);
  AddPlaceOptions(*s, "views per place in a batch");
  s->Add("lambda_d", &train::Stage1Options::lambda_d);  // a config key only
  AddRunArgs(c, *a, "output folder (checkpoints, logs, pretrain.safetensors)");
  AddStartModelArgs(c, *a);
  c->add_option("--db", *dbs, "reference database(s): views at one grid position form a place")
      ->required();
  c->add_option("--cell", *cell,
                "group views by ENU cells of this size in metres instead of grid indices");
  AddValidationArgs(c, *a);
  s->AddFlags(c);
  c->callback([a, s, dbs, cell, &global] {
    train::Stage1Options opt;
    opt.stage = "pretrain";
    opt.freeze.kind = train::FreezeKind::kAll;
    opt.lambda_d = 0;
    opt.lr = 1e-4;
    opt.epochs = 4;
    ResolveOptions(opt, *s, *a, global);
    nlohmann::json request = RequestOptions(opt, *s, *a);
    request["cell"] = *cell;
    std::vector<std::string> read = {a->config, a->weights, a->val_queries, a->val_db};
    read.insert(read.end(), dbs->begin(), dbs->end());
    train::CheckRunPaths("rim train pretrain", a->out, StageOutputs(opt.stage), read);
    const OutputLock lock = train::StartRun(
        a->out, "rim train pretrain", request,
        {{"--weights", InputFingerprint(a->weights)}, {"--db", train::InputFingerprints(*dbs)}},
        a->overwrite, StageOutputs(opt.stage), ProcessGroup().is_main());
    ProcessGroup().Barrier();
    nets::VprModel model = ModelFrom(*a, opt.device);
    std::vector<train::Place> places;
    for (const auto& db : *dbs) {
      auto p = train::PlacesFromDatabase(db, *cell);
      places.insert(places.end(), p.begin(), p.end());
    }
    spdlog::info("pretrain: {} places from {} database(s)", places.size(), dbs->size());
    train::TokenCache cache(model->backbone(), opt.height, opt.width, opt.device);
    auto r = train::TrainStage1(model, places, MaybeValidation(*a), opt, &cache);
    PrintReport("pretrain", r);
  });
}

void AddStage2Command(CLI::App* train_cmd, const GlobalOptions& global) {
  auto* c =
      train_cmd->add_subcommand("stage2", "Stage 2: triplet refinement on mined hard negatives");
  auto a = std::make_shared<TrainArgs>();
  auto s = std::make_shared<OptionSet<train::Stage2Options>>();
  AddTrainOptions(*s);
  AddStage2Options(*s);
  auto triplets = std::make_shared<std::string>();
  auto gallery = std::make_shared<std::vector<std::string>>();
  AddRunArgs(c, *a, "output folder");
  c->add_option("--weights", a->weights, "Stage-1 model (.safetensors)")->required();
  c->add_option("--triplets", *triplets, "triplet file from rim mine")->required();
  c->add_option("--queries", a->queries, "the queries.csv given to rim mine")->required();
  c->add_option("--gallery", *gallery, "the database folder(s) given to rim mine, same order")
      ->required();
  AddValidationArgs(c, *a);
  s->AddFlags(c);
  c->callback([a, s, triplets, gallery, &global] {
    train::Stage2Options opt;
    ResolveOptions(opt, *s, *a, global);
    std::vector<std::string> read = {a->config,  a->weights,     *triplets,
                                     a->queries, a->val_queries, a->val_db};
    read.insert(read.end(), gallery->begin(), gallery->end());
    train::CheckRunPaths("rim train stage2", a->out, StageOutputs("stage2"), read);
    const OutputLock lock =
        train::StartRun(a->out, "rim train stage2", RequestOptions(opt, *s, *a),
                        {{"--weights", InputFingerprint(a->weights)},
                         {"--triplets", InputFingerprint(*triplets)},
                         {"--queries", InputFingerprint(a->queries)},
                         {"--gallery", train::InputFingerprints(*gallery)}},
                        a->overwrite, StageOutputs("stage2"), ProcessGroup().is_main());
    ProcessGroup().Barrier();
    const c10::Device device = opt.device;
    nets::VprModel model = ModelFrom(*a, device);
    mining::Gallery q = mining::QueryImages(a->queries), g = mining::DbImages(*gallery);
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

void AddDistillCommand(CLI::App* train_cmd, const GlobalOptions& global) {
  auto* c = train_cmd->add_subcommand("distill",
                                      "local-decoder distillation from DeDoDe-G (paper Eq. 7-9)");
  auto a = std::make_shared<TrainArgs>();
  auto d = std::make_shared<DistillArgs>();
  auto s = std::make_shared<OptionSet<train::DistillOptions>>();
  AddTrainOptions(*s);
  AddDistillOptions(*s);
  AddRunArgs(c, *a, "output folder (last.safetensors, student.safetensors, distill_log.jsonl)");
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
  AddValidationArgs(c, *a, "validation queries.csv (UAV-reference pairs)",
                    "validation reference database (default: the first --db)");
  c->add_option("--val-neighbours", d->neighbours, "nearest reference views per validation query")
      ->capture_default_str();
  c->add_option("--val-ref-pairs", d->ref_pairs, "reference-reference validation pairs")
      ->capture_default_str();
  c->add_option("--seed-init", d->init_seed, "seed of random initialisations")
      ->capture_default_str();
  s->AddFlags(c);
  c->callback([a, d, s, &global] {
    train::DistillOptions opt;
    ResolveOptions(opt, *s, *a, global);
    const c10::Device device = opt.device;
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
    nlohmann::json request = RequestOptions(opt, *s, *a);
    for (const auto& [k, v] : std::map<std::string, std::string>{
             {"teacher_config", d->teacher_preset}, {"student_config", d->student_preset}})
      if (!v.empty()) request[k] = v;
    request["seed_init"] = d->init_seed;
    request["val_neighbours"] = d->neighbours;
    request["val_ref_pairs"] = d->ref_pairs;
    std::vector<std::string> read = {a->config,  a->weights,     d->teacher, d->teacher_dinov2,
                                     d->student, a->val_queries, a->val_db};
    read.insert(read.end(), d->dbs.begin(), d->dbs.end());
    read.insert(read.end(), d->queries.begin(), d->queries.end());
    train::CheckRunPaths("rim train distill", a->out,
                         {"last.safetensors", "distill_log.jsonl", "student.safetensors",
                          "student_last.safetensors"},
                         read);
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
    // A run that fails on its inputs before its first checkpoint leaves no run.json behind.
    const train::FailedStartCleanup cleanup(
        a->out, {"last.safetensors", "student.safetensors", "student_last.safetensors"},
        ProcessGroup().is_main());
    ProcessGroup().Barrier();
    train::DistillTeacher teacher = d->teacher.empty()
                                        ? train::MakeDistillTeacher(d->teacher_preset, d->init_seed)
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
      pairs =
          train::MakeValidationPairs(a->val_queries, a->val_db.empty() ? d->dbs.front() : a->val_db,
                                     d->neighbours, d->ref_pairs);
    }
    auto r = train::TrainDistill(retriever, student, teacher, images, pairs, opt);
    std::cout << "distill: " << r.steps << " steps"
              << (r.resumed_from ? " (resumed at " + std::to_string(r.resumed_from) + ")" : "")
              << ", final loss " << r.final_loss << ", " << r.images_per_second
              << " images/s (token caches "
              << (opt.cache_tokens ? std::to_string(r.cache_seconds) + " s" : std::string("off"))
              << "), peak RSS " << PeakRssBytes() / (1024.0 * 1024.0) << " MiB\n";
    if (r.half_error.images > 0) {
      std::cout << "  float16 caches (" << r.half_error.images
                << " images): token rel. error teacher " << r.half_error.teacher_token_rel
                << ", student " << r.half_error.student_token_rel
                << "; map cosine fp16 vs fp32 teacher mean " << r.half_error.teacher_map_cos_mean
                << " min " << r.half_error.teacher_map_cos_min << ", student mean "
                << r.half_error.student_map_cos_mean << " min " << r.half_error.student_map_cos_min
                << "\n";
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
      if (r.best_validated) {
        std::cout << "  best (step " << r.best_step << "): cosine " << r.best.cosine
                  << ", agreement " << r.best.agreement << "\n";
      } else {  // --max-steps ended the run before its first validation
        std::cout << "  best: no validation ran before the run ended; the student kept is the "
                     "last step's (step "
                  << r.best_step << "): cosine " << r.best.cosine << ", agreement "
                  << r.best.agreement << "\n";
      }
    }
    if (!r.best_checkpoint.empty())
      std::cout << "  student: " << r.best_checkpoint << " (last: " << r.last_checkpoint << ")\n";
  });
}

}  // namespace

void AddTrainCommands(CLI::App& app, const GlobalOptions& global) {
  auto* train_cmd = app.add_subcommand(
      "train", "retriever adaptation (stage1, stage2), local-decoder distillation (distill)");
  train_cmd->require_subcommand(1);
  AddStage1Command(train_cmd, global);
  AddPretrainCommand(train_cmd, global);
  AddStage2Command(train_cmd, global);
  AddDistillCommand(train_cmd, global);
  RequireFiniteFloats(app);  // no inf or NaN in any float option (data/core/cli_checks.h)
}

}  // namespace rim
