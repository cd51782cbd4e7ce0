// Teacher training on rendered correspondences (the DeDoDe recipe behind the RIM paper's
// Section 3.4 teacher): a DeDoDe-G descriptor (VGG stream + frozen DINOv2 + G decoder, any
// width/depth) and a DeDoDe keypoint detector trained on pairs of rendered views whose dense
// ground-truth correspondences come from their coordinate maps (data/db/correspondence.h,
// `rim pairs`). From random weights (tiny configuration, the demo) or fine-tuning the official
// dedode_descriptor_G.pth + dinov2_vitl14_pretrain.pth and dedode_detector_L.pth on a user's area.
//
// One step on a batch of pairs (A, B), images resized to height x width (multiple of 14):
//   GT        correspondences A -> B at the network resolution (depth-checked visibility)
//   keypoints A: `num_keypoints` pixels, a fraction `match_fraction` drawn among A's pixels
//             visible in B (their exact warps are B's matched keypoints), the rest distractors
//             drawn uniformly in each image at least `exclusion_px` from the matched keypoints
//   descriptor loss  DualSoftmaxCorrespondenceLoss (losses/correspondence.h): -log of the dual-
//             softmax probability of each GT match among all sampled keypoints of both images,
//             normalised descriptors, inverse temperature 20 (DeDoDe's)
//   detector loss    KeypointLikelihoodLoss: -log of the detector's image-wide softmax at
//             3D-consistent targets (DeDoDe maximises this likelihood at SfM-track keypoints,
//             which are DoG detections consistent in 3D). Our targets: Shi-Tomasi corners of A
//             and B whose ground-truth warp lands within `target_radius_px` of a corner of the
//             other image (both corners become targets) — detections repeatable by construction.
//             The same objective serves the official detector L and the tiny one.
//   loss = descriptor loss + detector_weight * detector loss, one AdamW over both models (the
//   VGG streams at lr * vgg_lr_factor, the decoders at lr, as DeDoDe-G trains).
// The DINOv2 is frozen (as in DeDoDe-G); its patch tokens are computed once per image and cached
// (cache_tokens). The VGG streams train unless train_vgg is false.
//
// Validation on held-out pairs (before and after training): top-`val_keypoints` detections of
// each image (DetectFromLogits: softmax, coverage re-weighting, top-k), then
//   repeatability   of the detections of A visible in B, the fraction with a detection of B within
//                   val_threshold_px of their warp (and B -> A; averaged), pooled over pairs;
//   precision       mutual-nearest-neighbour matches of the descriptors at those detections whose
//                   A keypoint warps within val_threshold_px of its matched B keypoint, over all
//                   MNN matches (a match of a point not visible in B is wrong), pooled;
//   corner baseline repeatability of as many Shi-Tomasi corners (the classical reference).
//
// Outputs in out_dir: teacher_log.jsonl, last.safetensors (resume: "descriptor.<key>",
// "detector.<key>", "dinov2.<key>", "optim.<param>.exp_avg|exp_avg_sq", "rng.cpu", metadata with
// step and options), and at the end
//   descriptor.safetensors  the descriptor's state dict under DeDoDe's key names plus the frozen
//                           ViT as "dinov2.<key>"; metadata "model" = "dedode.descriptor_g",
//                           "config" = {"descriptor": DedodeDescriptorOptionsToJson,
//                           "dinov2": DinoV2Config::ToJson} (what train/distill.h reads)
//   detector.safetensors    the detector's state dict (DeDoDe's key names); metadata "model" =
//                           "dedode.detector", "config" = nets::DedodeDetectorOptionsToJson
//                           (what nets::BuildRimModel reads)
#pragma once

#include <map>
#include <nlohmann/json_fwd.hpp>
#include <string>
#include <vector>

#include "data/db/pairs.h"
#include "infer/nets/dedode.h"
#include "infer/nets/dinov2.h"
#include "losses/correspondence.h"
#include "train/retriever.h"

namespace rim::train {

// Tiny DeDoDe detector: the tiny RIM model's (nets::RimModelConfig::Tiny(), VGG11-BN stream).
nets::DedodeDetectorOptions TinyDedodeDetectorOptions();

// The models being trained. The ViT is attached to the descriptor (frozen).
struct TeacherModels {
  nets::DedodeDescriptor descriptor{nullptr};
  nets::DinoVisionTransformer vit{nullptr};
  nets::DedodeDetector detector{nullptr};
};
// Fresh models from a preset: "tiny" (DinoV2Config::Tiny, the tiny G decoder and detector) or
// "paper" (ViT-L/14, DeDoDe-G, detector L), seeded.
TeacherModels MakeTeacherModels(const std::string& preset, uint64_t seed);
// From files; empty paths take the preset's fresh model for that part:
//   descriptor  dedode_descriptor_G.pth (options from its shapes) or our descriptor.safetensors
//               (which may carry the ViT as "dinov2.*")
//   dinov2      dinov2_vitl14_pretrain.pth (or any ViT state dict / safetensors with a config)
//   detector    dedode_detector_L.pth or our detector.safetensors
TeacherModels LoadTeacherModels(const std::string& preset, uint64_t seed,
                                const std::string& descriptor, const std::string& dinov2,
                                const std::string& detector);

void SaveTeacherDescriptor(const std::string& path, const TeacherModels& m,
                           const std::map<std::string, std::string>& extra_metadata = {});
void SaveTeacherDetector(const std::string& path, const TeacherModels& m,
                         const std::map<std::string, std::string>& extra_metadata = {});
// Strict by-name loads of our checkpoints (eval mode); the descriptor comes with its ViT attached.
nets::DedodeDetector LoadTeacherDetector(const std::string& path);

struct TeacherOptions : TrainOptions {
  TeacherOptions() {
    lr = 2e-4;            // decoders (DeDoDe-G: 2e-4)
    weight_decay = 1e-5;  // DeDoDe-G: 1e-5
    batch = 4;            // pairs per step
    epochs = 1;
    height = 224;
    width = 224;
    checkpoint_every = 50;
  }
  int num_keypoints = 512;       // sampled keypoints per image for the descriptor loss
  double match_fraction = 0.75;  // of them with a ground-truth match
  double exclusion_px = 3;       // distractors at least this far from matched keypoints
  losses::DualSoftmaxLossOptions dual_softmax;  // inverse temperature 20, normalised
  int detector_targets = 256;     // Shi-Tomasi corners per image considered as targets
  double target_radius_px = 1.5;  // 3D-consistency radius of the detector targets
  double detector_weight = 1.0;   // weight of the detector loss
  bool train_descriptor = true, train_detector = true;
  bool train_vgg = true;           // the VGG streams train (false: decoders only)
  double vgg_lr_factor = 0.05;     // VGG learning rate = lr * factor (DeDoDe-G: 1e-5 vs 2e-4)
  bool swap_pairs = true;          // randomly swap A and B per sample
  int val_keypoints = 256;         // detections per image in validation
  double val_threshold_px = 3;     // correctness radius in validation
  CorrespondenceOptions geometry;  // visibility test of the ground truth
  void Check() const;
};

// A training pair: images and coordinate maps of A and B.
struct TeacherPair {
  std::string image_a, coords_a, image_b, coords_b;
};
std::vector<TeacherPair> TeacherPairsFromRows(const std::vector<PairRow>& rows);

struct TeacherMetrics {
  double precision = 0;             // MNN match precision at val_threshold_px
  double repeatability = 0;         // detector repeatability at val_threshold_px
  double corner_repeatability = 0;  // Shi-Tomasi corners, same count
  double matches = 0;               // mean MNN matches per pair
  double correct = 0;               // mean correct MNN matches per pair
  int64_t pairs = 0;
  std::map<std::string, double> ToMap() const;
};

struct TeacherReport {
  int64_t steps = 0, resumed_from = 0;
  double final_loss = 0, final_descriptor_loss = 0, final_detector_loss = 0;
  double seconds_per_step = 0;   // mean over this run's steps
  double cache_seconds = 0;      // frozen-ViT token cache build
  TeacherMetrics before, after;  // validation (pairs == 0 when none given)
  std::string descriptor_checkpoint, detector_checkpoint;
};

// Trains `models` in place on `pairs`; validates on `val_pairs` (may be empty) before and after.
TeacherReport TrainTeacher(TeacherModels& models, const std::vector<TeacherPair>& pairs,
                           const std::vector<TeacherPair>& val_pairs,
                           const TeacherOptions& options);

// The validation metrics of the models on pairs at the options' resolution.
TeacherMetrics EvaluateTeacher(TeacherModels& models, const std::vector<TeacherPair>& pairs,
                               const TeacherOptions& options);

}  // namespace rim::train
