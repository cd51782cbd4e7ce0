#include "train/retriever.h"

#include <spdlog/spdlog.h>
#include <torch/torch.h>

#include <chrono>
#include <filesystem>
#include <future>
#include <nlohmann/json.hpp>
#include <random>
#include <unordered_map>

#include "data/core/check.h"
#include "data/core/choices.h"
#include "data/core/fs.h"
#include "data/core/progress.h"
#include "data/db/database.h"
#include "data/db/queries.h"
#include "infer/core/precision.h"
#include "infer/core/device.h"
#include "infer/core/image.h"
#include "infer/eval/recall.h"
#include "infer/weights/load.h"
#include "infer/weights/safetensors.h"
#include "infer/weights/state_dict.h"
#include "losses/metric_losses.h"
#include "train/common.h"
#include "train/distributed.h"
#include "train/loop.h"

namespace rim::train {
namespace fs = std::filesystem;
using weights::TensorMap;

namespace {

// Loads images (normalised, resized) into one (B, 3, H, W) tensor.
at::Tensor LoadBatch(const std::vector<std::string>& images, int height, int width) {
  std::vector<at::Tensor> v;
  v.reserve(images.size());
  for (const auto& p : images) v.push_back(LoadNetworkImage(p, height, width));
  return torch::stack(v);
}

void CheckCommon(const TrainOptions& o) {
  RIM_CHECK_GT(o.lr, 0) << "learning rate must be positive";
  RIM_CHECK_GE(o.weight_decay, 0) << "weight decay must be non-negative";
  RIM_CHECK_GT(o.epochs, 0) << "epochs must be positive";
  RIM_CHECK_GT(o.accumulate, 0) << "accumulate must be positive";
  RIM_CHECK(o.end_factor > 0 && o.end_factor <= 1) << "end_factor must be in (0, 1]";
  RIM_CHECK(o.height > 0 && o.width > 0 && o.height % 14 == 0 && o.width % 14 == 0)
      << "input size must be a positive multiple of 14, got " << o.height << "x" << o.width;
  RIM_CHECK_GT(o.checkpoint_every, 0) << "checkpoint_every must be positive";
  RIM_CHECK(o.max_steps >= 0 && o.validate_every >= 0) << "max_steps/validate_every must be >= 0";
  o.freeze.Check();
}

NamedParameters Named(nets::VprModel& model) {
  NamedParameters out;
  for (const auto& p : model->named_parameters()) out.emplace_back(p.key(), p.value());
  return out;
}

// Every rank starts from rank 0's parameters and buffers (before anything copies the model).
void BroadcastModel(nets::VprModel& model, DataParallel* dp) {
  if (!dp || !dp->active()) return;
  std::vector<at::Tensor> state;
  for (auto& t : model->parameters()) state.push_back(t);
  for (auto& t : model->buffers()) state.push_back(t);
  dp->Broadcast(state);
}

// What both stages share around the training loop (train/loop.h): `micro_batch_loss(m)` returns
// the loss of micro-batch m of the precomputed, seeded order of all epochs; `images_in(m)` its
// image count. The checkpoint holds "model.<key>", the stage's `meta_extra` and its extra tensors
// (save_extra / load_extra).
TrainReport RunLoop(const std::string& stage, nets::VprModel& model, int64_t num_micro_batches,
                    const TrainOptions& o, const ValidationSet& validation, TokenCache* cache,
                    const std::function<at::Tensor(int64_t)>& micro_batch_loss,
                    const std::function<int64_t(int64_t)>& images_in,
                    const std::map<std::string, std::string>& meta_extra,
                    const std::function<void(TensorMap&)>& save_extra,
                    const std::function<void(const TensorMap&)>& load_extra) {
  TrainReport report;
  const int64_t total_steps_all = (num_micro_batches + o.accumulate - 1) / o.accumulate;
  const int64_t total_steps =
      o.max_steps > 0 ? std::min<int64_t>(o.max_steps, total_steps_all) : total_steps_all;
  RIM_CHECK_GT(total_steps, 0) << stage << ": no training batches (too few samples for one batch)";
  std::vector<at::Tensor> params;
  for (auto& p : model->parameters()) {
    if (p.requires_grad()) params.push_back(p);
  }
  RIM_CHECK(!params.empty()) << stage << ": the freeze policy leaves nothing to train";
  DataParallel single;
  DataParallel& dp = o.parallel ? *o.parallel : single;
  const bool main_rank = dp.is_main();
  torch::optim::AdamW opt(params, torch::optim::AdamWOptions(o.lr).weight_decay(o.weight_decay));
  // Dropout draws from torch's default generator, which LibTorch seeds at random per process:
  // seeding it from the run's seed makes the same command give the same weights (rank 0 equals a
  // single process; other ranks get their own streams). A resume restores the saved state.
  torch::manual_seed(o.seed ^ (static_cast<uint64_t>(dp.rank()) * 0x9E3779B97F4A7C15ull));

  LoopOptions lo;
  lo.stage = stage;
  lo.out_dir = o.out_dir;
  lo.writer = main_rank;
  lo.total_steps = total_steps;
  lo.linear_schedule = o.linear_schedule;
  lo.end_factor = o.end_factor;
  lo.schedule_steps = total_steps;
  lo.base_lr = {o.lr};
  lo.checkpoint_every = o.checkpoint_every;
  lo.progress = o.progress;
  if (!validation.empty() && main_rank)
    lo.validate_at = ValidateEvery(o.validate_every, total_steps);
  lo.validation_key = "recall";
  Loop loop(lo, opt, Named(model));
  LoopHooks& hooks = loop.hooks;
  hooks.load_state = [&](const weights::SafetensorsFile& ck) {
    LoadPrefixed(*model, ck.tensors, "model.");
  };
  hooks.load_extra = [&](const weights::SafetensorsFile& ck) { load_extra(ck.tensors); };
  hooks.save_state = [&](TensorMap& out, std::map<std::string, std::string>& meta) {
    out = weights::StateDict(*model).WithPrefixAdded("model.");
    for (const auto& [k, v] : meta_extra) meta[k] = v;
    meta["config"] = model->config().ToJson().dump();
  };
  hooks.save_extra = [&](TensorMap& out) { save_extra(out); };
  hooks.validate = [&](int64_t, bool final) {
    if (final) {
      report.final_recall = Validate(model, validation, o.height, o.width, cache, o.progress);
      return LoopValidation{report.final_recall};
    }
    LoopValidation v{Validate(model, validation, o.height, o.width, cache, false)};
    model->train();
    return v;
  };
  int64_t images = 0;
  double last_loss = 0;
  hooks.step = [&](int64_t step) {
    double loss_sum = 0;
    int micro = 0;
    for (int64_t m = step * o.accumulate;
         m < std::min<int64_t>((step + 1) * o.accumulate, num_micro_batches); ++m) {
      at::Tensor loss = micro_batch_loss(m);
      RIM_CHECK(std::isfinite(loss.item<double>()))
          << stage << ": loss became non-finite at step " << step;
      if (loss.requires_grad()) (loss / o.accumulate).backward();  // false: this rank had no rows
      loss_sum += loss.item<double>();
      images += images_in(m);
      ++micro;
    }
    dp.AllReduceGradients(params);  // sum of the ranks' slices = gradient of the whole batch
    if (o.on_gradients) o.on_gradients(step, params);
    last_loss = loss_sum / std::max(1, micro);
    LoopStep r;
    char postfix[64];
    std::snprintf(postfix, sizeof(postfix), "loss=%.4f", last_loss);
    r.postfix = postfix;
    r.entry = {{"loss", last_loss}, {"images_per_s", images / std::max(1e-9, loop.seconds())}};
    return r;
  };

  const int64_t start_step = loop.Begin();
  report.resumed_from = start_step;
  if (start_step == 0 && !validation.empty() && main_rank && !loop.log().Has(0, "recall")) {
    report.initial_recall = Validate(model, validation, o.height, o.width, cache, o.progress);
    loop.LogValidation(0, report.initial_recall);
  }

  model->train();
  loop.Run();
  report.steps = total_steps;
  report.final_loss = last_loss;
  report.images_per_second = images / std::max(1e-9, loop.seconds());
  report.cache_seconds = cache ? cache->seconds_encoding() : 0.0;
  if (!validation.empty() && main_rank) loop.FinalValidation();
  model->eval();
  if (!o.out_dir.empty()) {
    report.checkpoint = o.out_dir + "/" + stage + ".safetensors";
    if (main_rank)
      SaveModel(report.checkpoint, model,
                {{"stage", stage}, {"steps", std::to_string(total_steps)}});
  }
  dp.Barrier();  // the other ranks return once the final model is on disk
  return report;
}

// The descriptor of a batch: from cached backbone outputs when the cache holds the images,
// else a full forward.
// Under bf16 the networks run in autocast and the descriptors come back as float32, so losses
// and similarities are always computed in float32.
at::Tensor Describe(nets::VprModel& model, const std::vector<std::string>& images, int h, int w,
                    TokenCache* cache, c10::Device device,
                    Precision precision = Precision::kFloat32) {
  AutocastGuard autocast(precision, device);
  if (cache) {
    nets::BackboneOutput b = cache->Get(images);
    return model->aggregator()->forward(b.features, b.token).to(torch::kFloat32);
  }
  return model->forward(LoadBatch(images, h, w).to(device)).to(torch::kFloat32);
}

}  // namespace

// ---------------------------------------------------------------------------------------------
const std::vector<std::pair<std::string, FreezeKind>>& FreezeKindChoices() {
  static const std::vector<std::pair<std::string, FreezeKind>> choices = {
      {"paper", FreezeKind::kPaper},
      {"last_blocks", FreezeKind::kLastBlocks},
      {"all", FreezeKind::kAll}};
  return choices;
}

std::string FreezeKindName(FreezeKind kind) {
  return ChoiceName(FreezeKindChoices(), kind, "the freeze policy");
}

void FreezePolicy::Check() const {
  FreezeKindName(kind);
  RIM_CHECK_GE(blocks, 0) << "freeze policy blocks must be >= 0";
}

int64_t ApplyFreezePolicy(nets::VprModel& model, const FreezePolicy& policy) {
  policy.Check();
  const int depth = model->config().backbone.model.depth;
  RIM_CHECK(policy.kind != FreezeKind::kLastBlocks || policy.blocks <= depth)
      << "freeze policy last_blocks=" << policy.blocks << " but the ViT has " << depth << " blocks";
  const int trainable_blocks = policy.kind == FreezeKind::kAll          ? depth
                               : policy.kind == FreezeKind::kLastBlocks ? policy.blocks
                                                                        : 0;
  model->backbone()->SetTrainableBlocks(trainable_blocks);
  int64_t count = 0;
  for (auto& p : model->named_parameters()) {
    const std::string& k = p.key();
    bool train = false;
    if (policy.kind == FreezeKind::kAll) {
      train = true;
    } else if (StartsWith(k, "aggregator.")) {
      train = !StartsWith(k, "aggregator.token_features.");
    } else if (StartsWith(k, "backbone.model.blocks.")) {
      const int block = std::stoi(k.substr(std::string("backbone.model.blocks.").size()));
      train = block >= depth - trainable_blocks;
    } else if (StartsWith(k, "backbone.model.norm.")) {
      train = trainable_blocks > 0;
    }
    p.value().set_requires_grad(train);
    if (train) count += p.value().numel();
  }
  return count;
}

std::vector<Place> LoadPlaces(const std::string& queries_csv, const std::string& positives_dir) {
  const auto queries = ReadQueriesCsv(queries_csv);
  const std::string qdir = fs::path(queries_csv).parent_path().string();
  ReferenceDb db = ReferenceDb::Open(positives_dir);
  std::map<std::string, std::vector<std::string>> positives;
  for (const ViewRow& v : db.views()) {
    const auto cut = v.id.rfind("_pos");
    if (cut == std::string::npos) continue;
    positives[v.id.substr(0, cut)].push_back(db.Path(v.image));
  }
  std::vector<Place> places;
  int64_t skipped = 0;
  for (const QueryRow& q : queries) {
    auto it = positives.find(q.id);
    if (it == positives.end() || !q.ecef_from_cam) {
      ++skipped;
      continue;
    }
    Place p;
    p.id = q.id;
    p.images.push_back((fs::path(qdir) / q.image).string());
    p.images.insert(p.images.end(), it->second.begin(), it->second.end());
    p.position = q.ecef_from_cam->translation;
    places.push_back(std::move(p));
  }
  if (skipped > 0)
    spdlog::warn("{}: {} queries without pose-near positives skipped", queries_csv, skipped);
  RIM_CHECK(!places.empty()) << queries_csv << ": no query has positives in " << positives_dir
                             << " (ids must be <query id>_pos<k>)";
  return places;
}

std::vector<Place> PlacesFromDatabase(const std::string& db_dir, double cell_m) {
  RIM_CHECK(std::isfinite(cell_m) && cell_m >= 0)
      << "place cell size must be >= 0 m, got " << cell_m;
  ReferenceDb db = ReferenceDb::Open(db_dir);
  const EnuFrame& area = db.area();
  std::map<std::pair<int64_t, int64_t>, Place> groups;
  int64_t ungridded = 0;
  for (const ViewRow& v : db.views()) {
    const Eigen::Vector3d enu = area.EcefToEnu(v.ecef_from_cam.translation);
    std::pair<int64_t, int64_t> key;
    if (cell_m > 0) {
      key = {int64_t(std::floor(enu.x() / cell_m)), int64_t(std::floor(enu.y() / cell_m))};
    } else if (v.ix >= 0 && v.iy >= 0) {
      key = {v.ix, v.iy};
    } else {
      ++ungridded;
      continue;
    }
    Place& p = groups[key];
    if (p.images.empty()) {
      p.id = "cell_" + std::to_string(key.first) + "_" + std::to_string(key.second);
      p.position = v.ecef_from_cam.translation;
    }
    p.images.push_back(db.Path(v.image));
  }
  if (ungridded > 0) {
    spdlog::warn("{}: {} views without grid indices skipped (group them with a cell size instead)",
                 db_dir, ungridded);
  }
  std::vector<Place> places;
  for (auto& [key, p] : groups) {
    if (p.images.size() >= 2) places.push_back(std::move(p));
  }
  RIM_CHECK(!places.empty()) << db_dir << ": no place with two or more views to pretrain on ("
                             << db.views().size()
                             << " views; render several yaws/pitches/altitudes per "
                             << "grid position, or give a cell size)";
  return places;
}

ValidationSet LoadValidationSet(const std::string& queries_csv, const std::string& db_dir) {
  ValidationSet v;
  ReferenceDb db = ReferenceDb::Open(db_dir);
  const EnuFrame& area = db.area();
  for (const ViewRow& row : db.views()) {
    v.db_images.push_back(db.Path(row.image));
    v.db_enu.push_back(area.EcefToEnu(row.ecef_from_cam.translation));
  }
  const std::string qdir = fs::path(queries_csv).parent_path().string();
  for (const QueryRow& q : ReadQueriesCsv(queries_csv)) {
    RIM_CHECK(q.ecef_from_cam.has_value())
        << queries_csv << ": validation query " << q.id << " has no ground truth";
    v.query_images.push_back((fs::path(qdir) / q.image).string());
    v.query_enu.push_back(area.EcefToEnu(q.ecef_from_cam->translation));
  }
  return v;
}

// ---------------------------------------------------------------------------------------------
TokenCache::TokenCache(nets::DinoV2Backbone backbone, int height, int width, c10::Device device,
                       bool half)
    : TokenCache(
          [backbone](const at::Tensor& x) mutable {
            const bool was_training = backbone->is_training();
            backbone->eval();
            nets::BackboneOutput out = backbone->forward(x);
            if (was_training) backbone->train();
            return out;
          },
          height, width, device, half) {}

TokenCache::TokenCache(EncodeFn encode, int height, int width, c10::Device device, bool half)
    : encode_(std::move(encode)), height_(height), width_(width), device_(device), half_(half) {
  RIM_CHECK(static_cast<bool>(encode_)) << "token cache: empty encoder function";
}

void TokenCache::Add(const std::vector<std::string>& images, int batch, bool progress) {
  std::vector<std::string> todo;
  for (const auto& p : images) {
    if (!index_.count(p) && std::find(todo.begin(), todo.end(), p) == todo.end()) todo.push_back(p);
  }
  if (todo.empty()) return;
  const auto t0 = std::chrono::steady_clock::now();
  torch::NoGradGuard no_grad;
  ProgressBar bar("token cache", int64_t(todo.size()), progress);
  auto slice = [&](size_t b0) {
    return std::vector<std::string>(todo.begin() + long(b0),
                                    todo.begin() + long(std::min(todo.size(), b0 + size_t(batch))));
  };
  std::future<at::Tensor> next =
      std::async(std::launch::async, LoadBatch, slice(0), height_, width_);
  for (size_t b0 = 0; b0 < todo.size(); b0 += size_t(batch)) {
    auto names = slice(b0);
    at::Tensor x = next.get();
    if (b0 + size_t(batch) < todo.size()) {
      next = std::async(std::launch::async, LoadBatch, slice(b0 + size_t(batch)), height_, width_);
    }
    nets::BackboneOutput out = encode_(x.to(device_));
    RIM_CHECK(out.features.defined()) << "token cache: the encoder returned no features";
    at::Tensor f = out.features.to(torch::kCPU);
    at::Tensor t = out.token.defined() ? out.token.to(torch::kCPU) : torch::zeros({f.size(0), 0});
    if (half_) f = f.to(torch::kHalf), t = t.to(torch::kHalf);
    for (size_t i = 0; i < names.size(); ++i) {
      index_[names[i]] = features_.size();
      features_.push_back(f[long(i)].clone());
      tokens_.push_back(t[long(i)].clone());
    }
    bar.Update(int64_t(names.size()));
  }
  bar.Finish();
  seconds_ += Seconds(t0);
}

nets::BackboneOutput TokenCache::Get(const std::vector<std::string>& images) const {
  std::vector<at::Tensor> f, t;
  for (const auto& p : images) {
    auto it = index_.find(p);
    RIM_CHECK(it != index_.end()) << "token cache has no entry for '" << p << "'";
    f.push_back(features_[it->second]);
    t.push_back(tokens_[it->second]);
  }
  nets::BackboneOutput out;
  out.features = torch::stack(f).to(device_).to(torch::kFloat);
  out.token = torch::stack(t).to(device_).to(torch::kFloat);
  return out;
}

void TokenCache::Save(const std::string& path) const {
  TensorMap m;
  nlohmann::json names = nlohmann::json::array();
  std::vector<std::string> ordered(features_.size());
  for (const auto& [name, i] : index_) ordered[i] = name;
  for (size_t i = 0; i < ordered.size(); ++i) {
    names.push_back(ordered[i]);
    m.Set("features." + std::to_string(i), features_[i]);
    m.Set("token." + std::to_string(i), tokens_[i]);
  }
  weights::WriteSafetensors(path, m,
                            {{"names", names.dump()},
                             {"height", std::to_string(height_)},
                             {"width", std::to_string(width_)}});
}

size_t TokenCache::Load(const std::string& path) {
  weights::SafetensorsFile f = weights::ReadSafetensors(path);
  RIM_CHECK(f.metadata.count("names") && f.metadata["height"] == std::to_string(height_) &&
            f.metadata["width"] == std::to_string(width_))
      << path << ": not a token cache for " << height_ << "x" << width_ << " inputs";
  nlohmann::json names = nlohmann::json::parse(f.metadata["names"]);
  size_t added = 0;
  for (size_t i = 0; i < names.size(); ++i) {
    const std::string n = names[i].get<std::string>();
    if (index_.count(n)) continue;
    index_[n] = features_.size();
    features_.push_back(f.tensors.At("features." + std::to_string(i)));
    tokens_.push_back(f.tensors.At("token." + std::to_string(i)));
    ++added;
  }
  return added;
}

// ---------------------------------------------------------------------------------------------
void TrainOptions::Check() const {
  CheckCommon(*this);
  RIM_CHECK_GT(batch, 0) << "batch must be positive";
}

void Stage1Options::Check() const {
  CheckCommon(*this);
  RIM_CHECK_EQ(batch, 0)
      << stage << " counts places, not images: give places_per_batch (--places-per-batch; "
      << "images per step = places_per_batch x images_per_place), not batch (" << batch << ")";
  RIM_CHECK_GE(images_per_place, 2) << "Stage 1 needs >= 2 images per place";
  RIM_CHECK_GE(places_per_batch, 2) << "Stage 1 needs >= 2 places per batch (negatives)";
  RIM_CHECK_GE(lambda_d, 0) << "lambda_d must be >= 0";
}

void Stage2Options::Check() const {
  CheckCommon(*this);
  RIM_CHECK_GT(batch, 0) << "batch must be positive";
  RIM_CHECK_GE(margin, 0) << "triplet margin must be >= 0";
  RIM_CHECK_GE(oversample, 1) << "oversample must be >= 1";
}

at::Tensor EncodeImages(nets::VprModel& model, const std::vector<std::string>& images, int height,
                        int width, int batch, TokenCache* cache, bool progress) {
  torch::NoGradGuard no_grad;
  const bool was_training = model->is_training();
  model->eval();
  const c10::Device device = model->parameters().front().device();
  if (cache) cache->Add(images, batch, progress);
  std::vector<at::Tensor> out;
  for (size_t b0 = 0; b0 < images.size(); b0 += size_t(batch)) {
    std::vector<std::string> names(
        images.begin() + long(b0),
        images.begin() + long(std::min(images.size(), b0 + size_t(batch))));
    out.push_back(Describe(model, names, height, width, cache, device).to(torch::kCPU));
  }
  if (was_training) model->train();
  if (out.empty()) return torch::empty({0, model->config().aggregator.DescriptorDim()});
  return torch::cat(out, 0);
}

std::map<std::string, double> Validate(nets::VprModel& model, const ValidationSet& v, int height,
                                       int width, TokenCache* cache, bool progress) {
  at::Tensor q = EncodeImages(model, v.query_images, height, width, 8, cache, progress);
  at::Tensor d = EncodeImages(model, v.db_images, height, width, 8, cache, progress);
  eval::RecallOptions ro;
  ro.ks = {1, 5, 10};
  at::Tensor ranked = eval::RankByInnerProduct(q, d, 10);
  return eval::RecallFromRanking(ranked, v.query_enu, v.db_enu, ro);
}

TrainReport TrainStage1(nets::VprModel& model, const std::vector<Place>& places,
                        const ValidationSet& validation, const Stage1Options& o,
                        TokenCache* cache) {
  o.Check();
  RIM_CHECK_GE(places.size(), 2) << "Stage 1 needs at least 2 places";
  const c10::Device device = o.device;
  model->to(device);
  BroadcastModel(model, o.parallel);
  const int64_t trainable = ApplyFreezePolicy(model, o.freeze);
  spdlog::info("{}: {} trainable parameters (policy {})", o.stage, trainable,
               FreezeKindName(o.freeze.kind));
  const bool use_cache = cache && o.cache_tokens && o.freeze.BackboneFrozen();
  TokenCache* c = use_cache ? cache : nullptr;

  // The frozen reference v_theta0: a deep copy of the model at the start (restored on resume).
  nets::VprModel reference(model->config());
  weights::LoadStateDict(*reference, weights::StateDict(*model));
  reference->to(device);
  reference->eval();
  for (auto& p : reference->parameters()) p.set_requires_grad(false);

  // Seeded batch order of all epochs: places shuffled, each contributes images_per_place images
  // (the anchor plus positives drawn without replacement, cycling when it has fewer).
  const int places_per_batch = o.places_per_batch;
  std::mt19937_64 rng(o.seed);
  std::vector<std::vector<std::string>> batches;
  std::vector<std::vector<int64_t>> labels;
  for (int e = 0; e < o.epochs; ++e) {
    std::vector<size_t> order(places.size());
    std::iota(order.begin(), order.end(), 0);
    std::shuffle(order.begin(), order.end(), rng);
    for (size_t b = 0; b + size_t(places_per_batch) <= order.size();
         b += size_t(places_per_batch)) {
      std::vector<std::string> imgs;
      std::vector<int64_t> lab;
      for (int k = 0; k < places_per_batch; ++k) {
        const Place& p = places[order[b + size_t(k)]];
        RIM_CHECK_GE(p.images.size(), 2) << "place " << p.id << " has no positive";
        std::vector<std::string> pos(p.images.begin() + 1, p.images.end());
        std::shuffle(pos.begin(), pos.end(), rng);
        imgs.push_back(p.images[0]);
        lab.push_back(int64_t(order[b + size_t(k)]));
        for (int j = 1; j < o.images_per_place; ++j) {
          imgs.push_back(pos[size_t(j - 1) % pos.size()]);
          lab.push_back(int64_t(order[b + size_t(k)]));
        }
      }
      batches.push_back(std::move(imgs));
      labels.push_back(std::move(lab));
    }
  }
  DataParallel single;
  DataParallel& dp = o.parallel ? *o.parallel : single;
  // This rank's share of a batch (all of it in a single process).
  auto local_share = [&](const std::vector<std::string>& imgs) {
    const auto [b, e] = dp.Share(int64_t(imgs.size()));
    return std::vector<std::string>(imgs.begin() + b, imgs.begin() + e);
  };
  if (c) {
    // Every image of the places (a single process), or this rank's shares of the batches.
    std::vector<std::string> all;
    if (!dp.active()) {
      for (const auto& p : places) all.insert(all.end(), p.images.begin(), p.images.end());
    }
    for (const auto& batch : batches) {
      if (!dp.active()) break;
      const auto mine = local_share(batch);
      all.insert(all.end(), mine.begin(), mine.end());
    }
    c->Add(all, 8, o.progress && dp.is_main());
  }
  losses::MultiSimilarityOptions ms;
  ms.alpha = o.ms_alpha;
  ms.beta = o.ms_beta;
  ms.base = o.ms_base;
  ms.miner_epsilon = o.miner_epsilon;

  // v_theta0 never changes: each image's reference descriptor is computed once (float32) and
  // reused by later epochs. With a frozen backbone but no token cache, one backbone pass per
  // batch feeds both aggregators.
  std::unordered_map<std::string, at::Tensor> reference_descriptors;
  auto micro = [&](int64_t m) {
    const auto imgs = local_share(batches[size_t(m)]);
    at::Tensor lab = torch::tensor(labels[size_t(m)], torch::kLong);
    at::Tensor v;
    nets::BackboneOutput shared;
    const Precision precision = o.precision;
    if (!c && o.freeze.BackboneFrozen()) {
      AutocastGuard autocast(precision, device);
      {
        torch::NoGradGuard ng;
        shared = model->backbone()->forward(LoadBatch(imgs, o.height, o.width).to(device));
      }
      v = model->aggregator()->forward(shared.features, shared.token).to(torch::kFloat32);
    } else {
      v = Describe(model, imgs, o.height, o.width, c, device, precision);
    }
    v = dp.AllGather(v);  // the whole batch's descriptors; gradients reach this rank's slice only
    at::Tensor loss = losses::MultiSimilarityLossWithMiner(v, lab.to(device), ms);
    if (o.lambda_d > 0) {
      std::vector<std::string> missing;
      for (const auto& name : imgs) {
        if (!reference_descriptors.count(name)) missing.push_back(name);
      }
      if (!missing.empty()) {
        torch::NoGradGuard ng;
        at::Tensor v0_new;
        if (shared.features.defined() && missing.size() == imgs.size()) {
          AutocastGuard autocast(precision, device);
          v0_new =
              reference->aggregator()->forward(shared.features, shared.token).to(torch::kFloat32);
        } else {
          v0_new = Describe(reference, missing, o.height, o.width, c, device, precision);
        }
        for (size_t i = 0; i < missing.size(); ++i)
          reference_descriptors[missing[i]] = v0_new[long(i)];
      }
      std::vector<at::Tensor> v0;
      for (const auto& name : imgs) v0.push_back(reference_descriptors.at(name));
      loss =
          loss + losses::DescriptorSelfDistillation(v, dp.AllGather(torch::stack(v0)), o.lambda_d);
    }
    return loss;
  };
  std::map<std::string, std::string> meta = {{"lambda_d", std::to_string(o.lambda_d)}};
  // The reference descriptors travel with the checkpoint: recomputing them after a resume in
  // other batch compositions would change them in the last bits and break bitwise resumption.
  std::vector<std::string> image_list;
  std::unordered_map<std::string, size_t> image_index;
  for (const auto& p : places) {
    for (const auto& img : p.images) {
      if (image_index.emplace(img, image_list.size()).second) image_list.push_back(img);
    }
  }
  auto save_extra = [&](TensorMap& out) {
    if (o.lambda_d <= 0) return;  // no self-distillation: the reference is never used
    const TensorMap state = weights::StateDict(*reference);
    for (const auto& [k, t] : state.items()) out.Set("reference." + k, t);
    for (const auto& [name, d] : reference_descriptors) {
      out.Set("reference_descriptor." + std::to_string(image_index.at(name)), d);
    }
  };
  auto load_extra = [&](const TensorMap& in) {
    if (o.lambda_d <= 0) return;
    LoadPrefixed(*reference, in, "reference.");
    const std::string prefix = "reference_descriptor.";
    for (const auto& [k, t] : in.items()) {
      if (!StartsWith(k, prefix)) continue;
      const size_t i = std::stoul(k.substr(prefix.size()));
      RIM_CHECK_LT(i, image_list.size())
          << "checkpoint reference descriptor " << i << " does not fit these places";
      reference_descriptors[image_list[i]] = t.to(device);
    }
  };
  return RunLoop(
      o.stage, model, int64_t(batches.size()), o, validation, c, micro,
      [&](int64_t m) { return int64_t(batches[size_t(m)].size()); }, meta, save_extra, load_extra);
}

TrainReport TrainStage2(nets::VprModel& model, const std::vector<TripletImages>& triplets,
                        const ValidationSet& validation, const Stage2Options& o,
                        TokenCache* cache) {
  o.Check();
  RIM_CHECK(!triplets.empty()) << "Stage 2 needs mined triplets, got none";
  const c10::Device device = o.device;
  model->to(device);
  BroadcastModel(model, o.parallel);
  const int64_t trainable = ApplyFreezePolicy(model, o.freeze);
  spdlog::info("stage2: {} trainable parameters (policy {}), {} triplets x{}", trainable,
               FreezeKindName(o.freeze.kind), triplets.size(), o.oversample);
  const bool use_cache = cache && o.cache_tokens && o.freeze.BackboneFrozen();
  TokenCache* c = use_cache ? cache : nullptr;
  std::mt19937_64 rng(o.seed);
  std::vector<size_t> pool;
  for (int e = 0; e < o.epochs; ++e) {
    std::vector<size_t> epoch;
    for (int r = 0; r < o.oversample; ++r)
      for (size_t i = 0; i < triplets.size(); ++i) epoch.push_back(i);
    std::shuffle(epoch.begin(), epoch.end(), rng);
    pool.insert(pool.end(), epoch.begin(), epoch.end());
  }
  const int64_t num_batches = int64_t((pool.size() + size_t(o.batch) - 1) / size_t(o.batch));
  DataParallel single;
  DataParallel& dp = o.parallel ? *o.parallel : single;
  // This rank's share [begin, end) of batch m's triplets in the pool.
  auto share = [&](int64_t m) {
    const size_t b0 = size_t(m) * size_t(o.batch),
                 b1 = std::min(pool.size(), size_t(m + 1) * size_t(o.batch));
    const auto [lo, hi] = dp.Share(int64_t(b1 - b0));
    return std::make_pair(b0 + size_t(lo), b0 + size_t(hi));
  };
  if (c) {
    std::vector<std::string> all;
    for (int64_t m = 0; m < num_batches; ++m) {
      const auto [lo, hi] = share(m);
      for (size_t i = lo; i < hi; ++i) {
        const auto& t = triplets[pool[i]];
        all.insert(all.end(), {t.anchor, t.positive, t.negative});
      }
    }
    c->Add(all, 8, o.progress && dp.is_main());
  }
  auto micro = [&](int64_t m) {
    std::vector<std::string> a, p, n;
    const auto [lo, hi] = share(m);
    for (size_t i = lo; i < hi; ++i) {
      a.push_back(triplets[pool[i]].anchor);
      p.push_back(triplets[pool[i]].positive);
      n.push_back(triplets[pool[i]].negative);
    }
    std::vector<std::string> all = a;
    all.insert(all.end(), p.begin(), p.end());
    all.insert(all.end(), n.begin(), n.end());
    // A rank whose share of a short last batch is empty contributes no rows (and no gradient).
    at::Tensor v = all.empty() ? torch::zeros({0, model->config().aggregator.DescriptorDim()},
                                              torch::TensorOptions().device(device))
                               : Describe(model, all, o.height, o.width, c, device, o.precision);
    const int64_t b = int64_t(a.size());
    // Gathered per role, so every rank evaluates the mean over the whole batch's triplets.
    return losses::TripletMarginLoss(dp.AllGather(v.narrow(0, 0, b)),
                                     dp.AllGather(v.narrow(0, b, b)),
                                     dp.AllGather(v.narrow(0, 2 * b, b)), o.margin);
  };
  auto images_in = [&](int64_t m) {
    return 3 * std::min<int64_t>(o.batch, int64_t(pool.size()) - m * o.batch);
  };
  return RunLoop(
      "stage2", model, num_batches, o, validation, c, micro, images_in,
      {{"margin", std::to_string(o.margin)}}, [](TensorMap&) {}, [](const TensorMap&) {});
}

void SaveModel(const std::string& path, nets::VprModel& model,
               const std::map<std::string, std::string>& extra_metadata) {
  std::map<std::string, std::string> meta = extra_metadata;
  meta["config"] = model->config().ToJson().dump();
  meta["model"] = "rim.vpr_model";
  weights::WriteSafetensors(path, weights::StateDict(*model), meta);
}

nets::VprModel LoadModel(const std::string& path) {
  weights::TensorFile f = weights::ReadTensorFile(path);
  nets::VprModelConfig config;
  try {  // the errors name the file
    if (f.metadata.count("config")) {
      config = nets::VprModelConfig::FromJson(nlohmann::json::parse(f.metadata["config"]));
    } else {
      config = nets::VprModelConfig::FromStateDict(weights::ExtractStateDict(f.tensors));
    }
  } catch (const nlohmann::json::exception& e) {
    RIM_FAIL() << path << ": malformed model config in the metadata: " << e.what();
  } catch (const Error& e) {
    RIM_FAIL() << path << ": " << e.what();
  }
  nets::VprModel model(config);
  try {
    weights::LoadStateDict(*model, weights::ExtractStateDict(f.tensors));
  } catch (const Error& e) {
    RIM_FAIL() << "cannot load " << path << ": " << e.what();
  }
  model->eval();
  return model;
}

}  // namespace rim::train
