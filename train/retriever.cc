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

namespace rim::train {
namespace fs = std::filesystem;
using weights::TensorMap;

namespace {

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

}  // namespace

// ---------------------------------------------------------------------------------------------
// Loads images (normalised, resized) into one (B, 3, H, W) tensor.
at::Tensor LoadImageBatch(const std::vector<std::string>& images, int height, int width) {
  std::vector<at::Tensor> v;
  v.reserve(images.size());
  for (const auto& p : images) v.push_back(LoadNetworkImage(p, height, width));
  return torch::stack(v);
}

// The descriptor of a batch: from cached backbone outputs when the cache holds the images,
// else a full forward.
// Under bf16 the networks run in autocast and the descriptors come back as float32, so losses
// and similarities are always computed in float32.
at::Tensor BatchDescriptors(nets::VprModel& model, const std::vector<std::string>& images, int h,
                            int w, TokenCache* cache, c10::Device device, Precision precision) {
  AutocastGuard autocast(precision, device);
  if (cache) {
    nets::BackboneOutput b = cache->Get(images);
    return model->aggregator()->forward(b.features, b.token).to(torch::kFloat32);
  }
  return model->forward(LoadImageBatch(images, h, w).to(device)).to(torch::kFloat32);
}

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
      std::async(std::launch::async, LoadImageBatch, slice(0), height_, width_);
  for (size_t b0 = 0; b0 < todo.size(); b0 += size_t(batch)) {
    auto names = slice(b0);
    at::Tensor x = next.get();
    if (b0 + size_t(batch) < todo.size()) {
      next = std::async(std::launch::async, LoadImageBatch, slice(b0 + size_t(batch)), height_,
                        width_);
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
    out.push_back(BatchDescriptors(model, names, height, width, cache, device).to(torch::kCPU));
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
