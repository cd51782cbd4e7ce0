// Local + global features of one image behind one interface, so the localizer (localizer.h) runs
// the same pipeline over every backend (the side-by-side comparison of Section 4.4):
//
//   "sift"      OpenCV SIFT keypoints/descriptors, matched by mutual nearest neighbours with
//               Lowe's ratio test; the global descriptor is SALAD's when a retriever is given
//               (--retriever / --retriever-model), else a classical thumbnail descriptor
//               (a 16 x 16 grey image, zero-mean, L2-normalised; for worlds with no trained net).
//   "separate"  the SALAD retriever (its own DINOv2 forward) plus a separate DeDoDe detector and
//               descriptor (DeDoDe-G runs its own DINOv2-L), dual-softmax matching (normalise,
//               inverse temperature 20, threshold 0.01): the two-backbone baseline.
//   "rim"       one shared forward of nets::RimModel gives global descriptor, dense descriptor map
//               and keypoints (Eq. (4) of the RIM paper); dual-softmax matching.
//
// Keypoints leave a backend in the image coordinates of the ORIGINAL input image (pixel centres
// at i + 0.5, data/geo/camera.h), whatever size the network ran at; NormalizedToPixels is the one
// place where the nets' [-1, 1] coordinates become pixels.
#pragma once

#include <ATen/core/Tensor.h>
#include <c10/core/Device.h>

#include <Eigen/Core>

#include <map>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "infer/core/precision.h"
#include "infer/match/matchers.h"
#include "infer/retrieval/index.h"

namespace rim::localize {

struct ImageFeatures {
  at::Tensor global;          // (D,) float32, L2-normalised
  at::Tensor keypoints;       // (N, 2) float32 image coordinates of the input image
  at::Tensor scores;          // (N,) float32
  at::Tensor descriptors;     // (N, C)
  int width = 0, height = 0;  // the input image's size
  // Milliseconds of Extract spent preparing the network input(s): resize, ImageNet normalisation,
  // host-to-device copy (SIFT: the grey conversion and downscale). The paper's latency protocol
  // excludes them (localizer.h StageTimes::paper_ms).
  double preprocess_ms = 0;
  // (h, w, C) float32 dense descriptor map of the network input (channels last, on the CPU), kept
  // by the learned backends
  // when they refine matches (BackendOptions::refine_px > 0, copied to refine_px); undefined
  // otherwise.
  at::Tensor dense;
  double refine_px = 0;
};

// Index pairs (query keypoint, reference keypoint).
using MatchPairs = std::vector<std::pair<int, int>>;

// The local-feature method of a backend (the three above).
enum class LocalMethod { kSift, kSeparate, kRim };

// By name: "sift", "separate", "rim" (--backend and --compare values, index folder names and
// report titles).
const std::vector<std::pair<std::string, LocalMethod>>& LocalMethodChoices();
std::string LocalMethodName(LocalMethod method);
LocalMethod ParseLocalMethod(const std::string& name);  // refuses other names, listing them
// A comma-separated list ("rim,separate,sift"), each method once and at least one; `what`
// (e.g. "rim eval: --compare") begins the errors.
std::vector<LocalMethod> ParseLocalMethods(const std::string& list, const std::string& what);

struct BackendOptions {
  LocalMethod kind = LocalMethod::kSift;
  // Global branch (sift, separate): dino_salad.ckpt / our safetensors; or a random-init preset.
  std::string retriever;        // weights path
  std::string retriever_model;  // preset ("tiny", "paper", ...) when no weights
  // separate: DeDoDe detector and descriptor weights (dedode_detector_L.pth,
  // dedode_descriptor_G.pth); empty paths give the tiny random-init presets (tests, smoke runs).
  std::string detector;
  std::string descriptor;
  std::string dinov2;  // G's ViT weights (dinov2_vitl14_pretrain.pth); empty: random
  // separate, without weight files: "tiny" (VGG11 detector, descriptor B on VGG11: tests, smoke
  // runs) or "paper" (detector L, descriptor G with a random DINOv2-L/14: benchmarks).
  std::string separate_preset = "tiny";
  // rim: our RimModel checkpoint (nets::SaveRimModel), or a preset for random init.
  std::string rim_model;
  std::string rim_preset = "tiny";
  int height = 322, width = 322;  // network input size (multiple of 14)
  int num_keypoints = 2000;       // keypoints per image (every backend)
  // sift
  double sift_ratio = 0.8;                 // Lowe's ratio test (second/first distance); 1 disables
  bool sift_mutual = true;                 // keep only mutual nearest neighbours
  int sift_max_side = 1024;                // images larger than this are downscaled before SIFT
  match::DualSoftmaxOptions dual_softmax;  // separate / rim
  // separate / rim: featuremetric refinement of the matched query points (RefineQueryPoints)
  // by up to this many pixels of the network input; 0 keeps the detector's keypoints. 2 px: on
  // the demo's test pairs it raises the matches correct at 1 px by ~40 % (README).
  double refine_px = 2;
  uint64_t seed = 0;  // random-init seed
  c10::Device device = c10::kCPU;
  // Network precision (autocast, infer/core/precision.h; outputs stay float32). Part of the index
  // identity: an index and its queries must use the same one.
  Precision precision = Precision::kFloat32;
  void Check() const;
};

class FeatureBackend {
 public:
  virtual ~FeatureBackend() = default;
  // Backend name and fingerprint of the weights and preprocessing (stored in the index).
  virtual retrieval::IndexIdentity Identity() const = 0;
  // What the features depend on, without the model file's path, for a confidence calibration to
  // be compared with (confidence.h): the rim backend gives its weights' fingerprint (the same for
  // a checkpoint and its export), input size, keypoints and precision. Empty for a backend that
  // reports none (its calibrations are compared by the index fingerprint only).
  virtual std::map<std::string, std::string> ModelDescription() const { return {}; }
  // The confidence calibration (JSON) that an exported archive carries (rim export
  // --calibration); empty when none.
  virtual std::string CarriedCalibration() const { return ""; }
  // rgb: (3, H, W) float32 in [0, 1] at the image's own size.
  virtual ImageFeatures Extract(const at::Tensor& rgb) = 0;
  // Matches of the query's features against one reference view's cached features.
  virtual MatchPairs Match(const ImageFeatures& query,
                           const retrieval::ViewFeatures& reference) = 0;
};

std::unique_ptr<FeatureBackend> MakeBackend(const BackendOptions& options);

// The rim backend's ModelDescription: weights fingerprint (deploy::RimWeightsFingerprint),
// "<width>x<height>", keypoints and precision name, as strings. rim export compares a calibration
// with it before carrying it.
std::map<std::string, std::string> RimModelDescription(const std::string& weights_fingerprint,
                                                       int width, int height, int64_t num_keypoints,
                                                       const std::string& precision);

// Normalised keypoints (N, 2) in [-1, 1] (pixel centres at x = (2 col + 1) / W - 1 of the
// network's W x H input) -> image coordinates of an image of width x height: u = (x + 1) / 2 *
// width (a pure scaling, so resizing needs no half-pixel shift in these coordinates); this is
// nets::NormalizedToPixel with the camera convention (infer/nets/keypoints.h).
at::Tensor NormalizedToPixels(const at::Tensor& normalized, int width, int height);

// Largest refinement radius (network pixels) and the step of the fine search.
inline constexpr double kMaxRefinePx = 8;
inline constexpr double kRefineStepPx = 0.5;

// The query-image points of `matches` (image coordinates), what verification and PnP use: the
// query keypoints, or, when the query carries its dense map (ImageFeatures::dense), their
// refinement against the matched reference descriptors (RefineQueryPoints at query.refine_px).
std::vector<Eigen::Vector2d> MatchedQueryPoints(const ImageFeatures& query,
                                                const at::Tensor& reference_descriptors,
                                                const MatchPairs& matches);

// Featuremetric refinement of matched query points (the one-sided keypoint adjustment of
// Pixel-Perfect SfM): each matched query keypoint moves, by at most `radius_px` pixels of the
// network input along each axis, to where the query's dense map (ImageFeatures::dense, sampled
// bilinearly) has the highest cosine similarity to the matched reference descriptor. The search
// visits whole map pixels within the radius, then the half-pixel neighbours of the best, and a
// 1-D parabola per axis through its half-pixel neighbours places the peak between them. Returns
// image coordinates, one per match.
std::vector<Eigen::Vector2d> RefineQueryPoints(const ImageFeatures& query,
                                               const at::Tensor& reference_descriptors,
                                               const MatchPairs& matches, double radius_px);

// Dual-softmax matches (match/matchers.h) of the query against one view, as index pairs.
MatchPairs DualSoftmaxPairs(const ImageFeatures& query, const retrieval::ViewFeatures& reference,
                            const match::DualSoftmaxOptions& options);

}  // namespace rim::localize
