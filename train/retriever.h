// Retriever adaptation (RIM paper, Section 3.3, Eq. (3), Section 4.2): Stage 1 (multi-similarity
// + descriptor self-distillation on places of a real UAV anchor and its pose-near rendered
// positives) and Stage 2 (triplet refinement on mined hard negatives), as LibTorch training.
// This header holds what the retriever's training shares (freeze policies, places, the token
// cache, validation sets, options, model files); Stage 1 and Stage 2 themselves are in
// train/stages.cc, on the training loop of train/loop.h.
//
// Frozen-backbone caching: under the paper's freeze policy the DINOv2 backbone never changes, so
// its outputs (cls token + patch tokens) are computed once per image (TokenCache) and reused by
// every epoch, by both stages and by mining. Only SALAD's aggregator then runs per step.
//
// Checkpoints are safetensors: "model.<key>" for the whole VPR model (dino_salad key names),
// "optim.<key>.exp_avg|exp_avg_sq" for AdamW, "rng.cpu" for the generator, and metadata with the
// model config, the options and the step. A run killed at any point resumes from its last
// checkpoint and ends with the same weights as an uninterrupted run.
#pragma once

#include <Eigen/Core>
#include <functional>
#include <map>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "infer/core/precision.h"
#include "infer/nets/vpr_model.h"

namespace rim::train {

class DataParallel;

// Which parameters train:
//   kPaper       DINOv2 and SALAD's global-token projection frozen; cluster, score and dust bin
//                train;
//   kLastBlocks  additionally the last `blocks` ViT blocks (and the final norm) train;
//   kAll         everything trains.
enum class FreezeKind { kPaper, kLastBlocks, kAll };
// By name: "paper", "last_blocks", "all" (--freeze, config key "freeze", run manifests, logs).
const std::vector<std::pair<std::string, FreezeKind>>& FreezeKindChoices();
std::string FreezeKindName(FreezeKind kind);

struct FreezePolicy {
  FreezeKind kind = FreezeKind::kPaper;
  int blocks = 0;  // for kLastBlocks
  void Check() const;
  bool BackboneFrozen() const {
    return kind == FreezeKind::kPaper || (kind == FreezeKind::kLastBlocks && blocks == 0);
  }
};

// Sets requires_grad on every parameter per the policy; returns the trainable element count.
int64_t ApplyFreezePolicy(nets::VprModel& model, const FreezePolicy& policy);

// One place of Stage 1: a real UAV anchor first, then its pose-near rendered positives.
struct Place {
  std::string id;
  std::vector<std::string> images;                     // absolute paths, anchor first
  Eigen::Vector3d position = Eigen::Vector3d::Zero();  // anchor position (ENU or ECEF, metres)
};

// Places from a query set (queries.csv with ground truth) and a positives database whose view ids
// are "<query id>_pos<k>" (what `rim positives` renders). Queries without positives are skipped
// with a warning; none at all is an error.
std::vector<Place> LoadPlaces(const std::string& queries_csv, const std::string& positives_dir);

// Places for pretraining from rendered references alone (the tiny retriever has no
// pretrained start, so it first learns places on the references, the SALAD recipe with the
// backbone trainable): the views of a database grouped by their grid position (ix, iy), every
// altitude, pitch and yaw rendered there being one place. With `cell_m` > 0, views are grouped
// instead by the cell of that size their camera centre falls in (ENU at the area origin), which
// also works for non-grid views. Groups with fewer than two views are dropped; none left is an
// error naming the database.
std::vector<Place> PlacesFromDatabase(const std::string& db_dir, double cell_m = 0);

// Backbone outputs per image, computed once (float16 on the CPU by default) and kept in memory;
// optionally persisted to a safetensors file so later commands (Stage 2, mining) reuse them.
// Any frozen encoder can fill it (the distillation caches the teacher's DINOv2-L tokens too).
class TokenCache {
 public:
  // Maps a normalised image batch (B, 3, H, W) on the cache's device to its outputs; called under
  // NoGrad. `features` is required, `token` may be undefined.
  using EncodeFn = std::function<nets::BackboneOutput(const at::Tensor& images)>;
  // The retriever's backbone, run in eval mode.
  TokenCache(nets::DinoV2Backbone backbone, int height, int width, c10::Device device,
             bool half = true);
  TokenCache(EncodeFn encode, int height, int width, c10::Device device, bool half = true);
  // Encodes the images not cached yet, `batch` at a time, with a progress bar; image loading of
  // the next batch overlaps the forward of the current one.
  void Add(const std::vector<std::string>& images, int batch = 8, bool progress = true);
  bool Contains(const std::string& image) const { return index_.count(image) > 0; }
  // Stacked outputs for `images` on `device` (float32).
  nets::BackboneOutput Get(const std::vector<std::string>& images) const;
  size_t size() const { return features_.size(); }
  void Save(const std::string& path) const;
  // Adds the entries of a saved cache (must match the input size); returns how many were read.
  size_t Load(const std::string& path);
  double seconds_encoding() const { return seconds_; }

 private:
  EncodeFn encode_;
  int height_, width_;
  c10::Device device_;
  bool half_;
  std::map<std::string, size_t> index_;
  std::vector<at::Tensor> features_, tokens_;
  double seconds_ = 0;
};

// Options shared by both stages (defaults: the paper's Stage 1).
struct TrainOptions {
  double lr = 6e-5;              // AdamW learning rate (paper: 6e-5 Stage 1, 7e-5 Stage 2)
  double weight_decay = 9.5e-9;  // AdamW weight decay (SALAD's value)
  int batch = 32;                // images per step (Stage 1) / triplets per step (Stage 2)
  int epochs = 1;                // passes over the data (paper: one)
  int accumulate = 1;            // gradient accumulation steps per optimiser step
  bool linear_schedule = false;  // linear decay of the learning rate to lr * end_factor
  double end_factor = 0.2;
  uint64_t seed = 0;              // batch order and dropout (the same seed, the same weights)
  int height = 322, width = 322;  // network input (multiple of 14)
  FreezePolicy freeze;
  bool cache_tokens = true;   // reuse frozen-backbone outputs (only when the policy allows)
  std::string out_dir;        // checkpoints, logs
  int checkpoint_every = 50;  // optimiser steps between checkpoints (and at the end)
  int validate_every = 0;     // optimiser steps between validations (0: at the end only)
  int max_steps = 0;          // stop after this many optimiser steps (0: all epochs)
  bool progress = true;
  c10::Device device = c10::kCPU;
  // Training forwards in float32 or bfloat16 (autocast: matrix products in bfloat16, descriptors,
  // losses and the optimiser in float32; ~1.4x faster cached Stage-1 steps on AVX512-BF16 CPUs).
  // Validation encodes in float32 either way.
  Precision precision = Precision::kFloat32;
  // Data parallel group (train/distributed.h; not owned). Null or world 1: one process. Every rank
  // runs the same batch order; each encodes its share of a batch, the descriptors are gathered and
  // gradients summed, so the result equals one process on the combined batch.
  DataParallel* parallel = nullptr;
  // Called after each optimiser step's gradients are complete (summed over ranks), before the
  // update: the trainable parameters, whose grad() holds them. For diagnostics and tests.
  std::function<void(int64_t step, const std::vector<at::Tensor>& params)> on_gradients;
  virtual ~TrainOptions() = default;
  void Check() const;
};

struct Stage1Options : TrainOptions {
  // A Stage-1 batch counts places, as SALAD's GSV-Cities data module does (batch_size places x
  // img_per_place images; the paper's "batch 32" = 32 places): places_per_batch x
  // images_per_place images per step. `batch` (images) is not used by Stage 1 and must stay 0.
  Stage1Options() { batch = 0; }
  std::string stage = "stage1";  // names the checkpoint, the log and the final model file
  int places_per_batch = 32;     // places per step (paper: 32), each an anchor with its positives
  int images_per_place = 4;      // anchor + 3 positives
  int images_per_batch() const { return places_per_batch * images_per_place; }
  double lambda_d = 0.5;  // self-distillation weight (paper: 0.5)
  double ms_alpha = 1.0, ms_beta = 50.0, ms_base = 0.0, miner_epsilon = 0.1;
  void Check() const;
};

struct Stage2Options : TrainOptions {
  Stage2Options() {
    lr = 7e-5;
    batch = 16;
  }
  double margin = 0.3;  // triplet margin (paper: 0.3)
  int oversample = 10;  // passes over the triplet pool per epoch (paper: 10x)
  void Check() const;
};

// Held-out evaluation data: query images with positions and a database with positions, in the
// same metric frame (ENU at the area origin).
struct ValidationSet {
  std::vector<std::string> query_images;
  std::vector<Eigen::Vector3d> query_enu;
  std::vector<std::string> db_images;
  std::vector<Eigen::Vector3d> db_enu;
  bool empty() const { return query_images.empty(); }
};
// From a query set and a reference database folder.
ValidationSet LoadValidationSet(const std::string& queries_csv, const std::string& db_dir);

struct TrainReport {
  int64_t steps = 0;         // optimiser steps done in total (including resumed ones)
  int64_t resumed_from = 0;  // step of the checkpoint the run started from (0: fresh)
  double final_loss = 0;
  double images_per_second = 0;  // training throughput (excluding the one-off cache build)
  double cache_seconds = 0;      // time spent encoding images into the token cache
  std::map<std::string, double> initial_recall, final_recall;  // on the validation set
  std::string checkpoint;                                      // path of the final checkpoint
};

// Stage 1 from `model` (modified in place). The frozen reference v_theta0 is a deep copy taken at
// the start of training (or restored from the checkpoint on resume).
TrainReport TrainStage1(nets::VprModel& model, const std::vector<Place>& places,
                        const ValidationSet& validation, const Stage1Options& options,
                        TokenCache* cache = nullptr);

struct TripletImages {
  std::string anchor, positive, negative;
};
TrainReport TrainStage2(nets::VprModel& model, const std::vector<TripletImages>& triplets,
                        const ValidationSet& validation, const Stage2Options& options,
                        TokenCache* cache = nullptr);

// Normalised, resized images as one (B, 3, H, W) tensor.
at::Tensor LoadImageBatch(const std::vector<std::string>& images, int height, int width);

// The descriptors (B, D) of one batch, with gradient: the aggregator on the cache's backbone
// outputs when a cache is given, else the whole model. Under bf16 the networks run in autocast
// and the descriptors come back as float32, so losses and similarities are computed in float32.
at::Tensor BatchDescriptors(nets::VprModel& model, const std::vector<std::string>& images,
                            int height, int width, TokenCache* cache, c10::Device device,
                            Precision precision = Precision::kFloat32);

// Global descriptors (N, D) of images with the model (through the cache when given).
at::Tensor EncodeImages(nets::VprModel& model, const std::vector<std::string>& images, int height,
                        int width, int batch, TokenCache* cache, bool progress);

// Recall@1/5/10 at 25/50 m (3D and XY) of the model on a validation set.
std::map<std::string, double> Validate(nets::VprModel& model, const ValidationSet& validation,
                                       int height, int width, TokenCache* cache, bool progress);

// Our model checkpoints: safetensors with the model config in metadata["config"].
void SaveModel(const std::string& path, nets::VprModel& model,
               const std::map<std::string, std::string>& extra_metadata = {});
nets::VprModel LoadModel(const std::string& path);

}  // namespace rim::train
