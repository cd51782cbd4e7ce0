// Local-decoder distillation (RIM paper, Section 3.4, Eq. (7)-(9), Section 4.2): the RIM student
// decoder psi learns the dense descriptors D_T of a frozen DeDoDe-G teacher (DINOv2-L + VGG19-BN
// + G decoder) from the frozen, shared DINOv2-B token field of the adapted retriever. Only psi
// trains; the retriever (backbone + SALAD), the student's VGG stream and the detector stay
// frozen, so the global descriptor is unchanged by construction (Eq. (8)).
//
// One step on a batch of images x:   (all under NoGrad except the student decoder)
//   V    = VGG(x)                    teacher and student share one VGG pass when their VGG
//                                    streams hold identical weights (the default: the student's
//                                    stream is initialised from the teacher's)
//   F_L  = DINOv2-L(x)               teacher tokens — from the teacher token cache
//   D_T  = G-decoder(V, F_L)
//   F_B  = DINOv2-B(x)               the retriever's token field — from the student token cache
//   D_S  = psi(V_student, F_B)       with gradient
//   loss = LocalDistillationLoss(D_S, D_T)  (losses/local_distill.h)
// The two token caches (TokenCache of train/retriever.h, float16 by default) are filled once per
// image before training, so the ViTs never run inside the loop.
//
// Validation (pairs from poses, see MakeValidationPairs): dense maps of both models are sampled on
// a regular grid of pixel centres (stride val_stride px, offset stride / 2; no detector), then
//   cosine     mean over images and grid points of cos(D_S, D_T)
//   agreement  of the teacher's mutual-nearest-neighbour matches (i, j) between the two images of
//              a pair (cosine similarity of the grid descriptors), the fraction the student
//              reproduces: the student has an MNN match (i, j') with j' within val_agree_px of j
//              (Chebyshev distance in pixels; default one grid stride, i.e. j or one of its 8
//              neighbours), pooled over all pairs. exact_agreement requires j' = j. (Neighbouring
//              grid points carry nearly equal descriptors, so the exact index is a fragile target.)
//   inliers    USAC-MAGSAC fundamental-matrix inliers (cv::findFundamentalMat, val_ransac_px px,
//              confidence 0.999) of each model's MNN matches, mean per pair (0 below 8 matches)
// The teacher's side is computed once (the teacher is frozen). The checkpoint with the best
// validation `select_metric` is kept.
//
// Checkpoints (safetensors): <out>/last.safetensors holds "student.<key>" (the RimStudent state
// dict), "optim.<key>.exp_avg|exp_avg_sq" and metadata (step, best metric, optimiser steps,
// options) so a killed run resumes to the same weights as an uninterrupted one;
// <out>/student.safetensors (best validation) and <out>/student_last.safetensors (end of
// training) are plain RimStudent checkpoints (SaveRimStudent in infer/nets/dedode_config.h).
#pragma once

#include <functional>
#include <map>
#include <string>
#include <vector>

#include "infer/nets/dedode.h"
#include "infer/nets/rim_student.h"
#include "infer/nets/vpr_model.h"
#include "losses/local_distill.h"
#include "train/retriever.h"

namespace rim::train {

// Paper defaults (Section 4.2): 518 x 518, batch 4, AdamW 1e-4, at most 100 epochs.
// What picks the best student checkpoint in validation: the mean descriptor cosine to the
// teacher, or the agreement of their matches.
enum class SelectMetric { kCosine, kAgreement };
// By name: "cosine", "agreement" (config key "select_metric", run manifests).
const std::vector<std::pair<std::string, SelectMetric>>& SelectMetricChoices();
std::string SelectMetricName(SelectMetric metric);

struct DistillOptions : TrainOptions {
  DistillOptions() {
    lr = 1e-4;
    weight_decay = 1e-2;  // torch.optim.AdamW's default (the paper does not state one)
    batch = 4;
    epochs = 100;
    height = width = 518;
    checkpoint_every = 100;
  }
  losses::LocalDistillOptions loss;  // Eq. (9) weights (1.0, 0.5, 0.1), 20 % hard pixels
  bool cache_half = true;            // float16 token caches (float32 otherwise)
  // Validation: every validate_every steps, or at the end of every epoch when 0.
  int val_batch = 4;           // images per validation forward
  int val_stride = 8;          // grid stride (px) of the sampled descriptors
  double val_agree_px = 8;     // a reproduced match lands within this (px) of the teacher's
  double val_ransac_px = 8.0;  // USAC-MAGSAC threshold (px)
  SelectMetric select_metric = SelectMetric::kCosine;  // picks the best checkpoint
  void Check() const;
};

// A validation pair: two images whose views overlap (from their poses).
struct DistillPair {
  std::string a, b;
  std::string kind;  // "uav-ref" or "ref-ref"
};

// Training images: every view of the reference databases, then every image of the query sets.
std::vector<std::string> DistillTrainingImages(const std::vector<std::string>& db_dirs,
                                               const std::vector<std::string>& queries_csvs);

// Validation pairs from poses. With h(v) the heading (yaw) of a view:
//   uav-ref: each query (with ground truth) with its `neighbours` nearest reference views by
//            camera-centre distance among those whose heading differs by <= 45 degrees
//            (the descriptors are upright);
//   ref-ref: `ref_pairs` reference views spread evenly over the database, each with its nearest
//            view at another position (> 1 cm away) within 45 degrees of heading.
// Queries or views without such a neighbour are skipped; no pair at all is an error.
std::vector<DistillPair> MakeValidationPairs(const std::string& queries_csv,
                                             const std::string& db_dir, int neighbours = 2,
                                             int ref_pairs = 16);

// The frozen teacher: the DeDoDe-G descriptor and the DINOv2 it reads (attached, not owned by
// the descriptor's state dict).
struct DistillTeacher {
  nets::DedodeDescriptor descriptor{nullptr};
  nets::DinoVisionTransformer vit{nullptr};
};
// From files: `descriptor_path` is the official dedode_descriptor_G.pth (options from its shapes)
// or our safetensors (metadata "config": the DeDoDe descriptor options, or an object with
// "descriptor" and optionally "dinov2" configs; the ViT's weights may travel inside the file as
// "dinov2.*"); `dinov2_path` the official dinov2_vitl14_pretrain.pth (or a safetensors ViT), not
// needed when the descriptor file holds the ViT. Frozen, eval mode.
DistillTeacher LoadDistillTeacher(const std::string& descriptor_path,
                                  const std::string& dinov2_path);
// A randomly initialised teacher from a preset ("tiny": DinoV2Config::Tiny + the tiny G decoder;
// "paper": ViT-L/14 + DeDoDe-G), for smoke tests.
DistillTeacher MakeDistillTeacher(const std::string& preset, uint64_t seed,
                                  int64_t descriptor_dim = 256);

// A fresh student for a retriever and a teacher: "paper" (native-768 layout on the retriever's
// width) or "tiny", descriptor_dim = the teacher's; the frozen VGG stream is copied from the
// teacher's when the depths match.
nets::RimStudent MakeDistillStudent(const std::string& preset, const nets::VprModel& retriever,
                                    const DistillTeacher& teacher, uint64_t seed);

struct DistillMetrics {
  double cosine = 0;           // mean cos(D_S, D_T) on the validation grids
  double agreement = 0;        // pooled fraction of the teacher's MNN matches reproduced
  double exact_agreement = 0;  // the same, same grid point required
  double student_inliers = 0;  // mean USAC-MAGSAC inliers per pair, student matches
  double teacher_inliers = 0;  // the same for the teacher's matches
  double student_matches = 0, teacher_matches = 0;  // mean MNN matches per pair
  std::map<std::string, double> agreement_by_kind;  // "uav-ref", "ref-ref"
  int64_t pairs = 0;
};

// What the float16 token caches cost, measured on a few images: relative error of the tokens
// (max |f16 - f32| / max |f32|) and the mean / minimum per-pixel cosine between the maps decoded
// from float16 and from float32 tokens (teacher; student at its current weights).
struct HalfCacheError {
  double teacher_token_rel = 0, student_token_rel = 0;
  double teacher_map_cos_mean = 1, teacher_map_cos_min = 1;
  double student_map_cos_mean = 1, student_map_cos_min = 1;
  int64_t images = 0;
};

struct DistillReport {
  int64_t steps = 0;
  int64_t resumed_from = 0;
  double final_loss = 0;
  double images_per_second = 0;  // training throughput, excluding the one-off cache fill
  double cache_seconds = 0;      // time spent filling both token caches
  DistillMetrics initial, final_metrics, best;
  int64_t best_step = 0;
  // Whether a validation during training picked the best checkpoint; false when none ran before
  // the run ended (--max-steps before the first validation): student.safetensors is then the last
  // step's, and `best` / `best_step` are the final validation's and the last step.
  bool best_validated = false;
  HalfCacheError half_error;  // measured when float16 caches are used
  std::string best_checkpoint, last_checkpoint;
};

// Data-parallel hook: called once per optimiser step after every micro-batch's backward, with
// the trainable parameters (the decoder's, in named_parameters order) whose .grad() hold this
// process's gradients. Empty: options.parallel's AllReduceGradients (train/distributed.h; each
// rank takes its Share of every batch, its loss scaled by its share, so the summed gradients are
// those of the whole batch; only the decoder's BatchNorm statistics stay per rank), which is the
// identity in a single process.
using GradientReducer = std::function<void(const std::vector<at::Tensor>& trainable)>;

// Distils `student` (only its decoder/adapter train) from `teacher` on the retriever's frozen
// tokens. Resumes from <out_dir>/last.safetensors when present.
DistillReport TrainDistill(nets::VprModel& retriever, nets::RimStudent& student,
                           DistillTeacher& teacher, const std::vector<std::string>& train_images,
                           const std::vector<DistillPair>& val_pairs, const DistillOptions& options,
                           const GradientReducer& reduce = {});

// The trainable part of a student: every parameter outside encoder.* (the VGG stream).
std::vector<std::pair<std::string, at::Tensor>> StudentTrainableParameters(
    nets::RimStudent& student);

// Validation metrics of the current student (no training).
DistillMetrics ValidateDistill(nets::VprModel& retriever, nets::RimStudent& student,
                               DistillTeacher& teacher, const std::vector<DistillPair>& pairs,
                               const DistillOptions& options);

}  // namespace rim::train
