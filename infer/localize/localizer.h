// The localization pipeline of Section 3.5 of the RIM paper, one query at a time:
//   1. encode the query (FeatureBackend::Extract: global descriptor, keypoints, descriptors);
//   2. Top-K reference views by inner product of global descriptors (exact, chunked; Eq. 5), the
//      list kept to `retrieval_depth` views for retrieval Recall@K;
//   3. match the query against each candidate's cached features (the DatabaseIndex);
//   4. verify each candidate with a USAC-MAGSAC fundamental matrix (8 px at 322 px, scaled to
//      the query) and re-rank the candidates by inlier count (ties: retrieval score);
//   5. lift the re-ranked Top-1's inlier matches through its coordinate map to 3D points (ECEF
//      relative to the area origin, double) and solve the pose by RANSAC-PnP + LM refinement
//      (Eq. 12 of the paper).
// By default the pipeline always solves, as the paper's does (it reports the PnP solver-return
// rate and has no reject option): PnP runs on the Top-1's fundamental inliers, or on all its
// matches when no fundamental matrix was found. `min_verified_inliers` > 0 is a gate instead: a
// Top-1 with fewer fundamental inliers gets no pose. Each result keeps the Top-1's fundamental
// inlier count and the PnP inlier ratio, the inputs of a calibrated reject option.
// Every data-dependent failure (unreadable image, a gated Top-1, a missing or corrupt coordinate
// map, PnP without a pose) ends that query with ok = false and a reason; the caller's run goes on.
//
// Robustness switches (Supplementary "Robustness Boundaries"): image-level ones change the query
// image before encoding (a centred rectangle covering `occlusion_fraction` of the image area
// filled with the ImageNet mean RGB; Gaussian RGB noise of sigma in 8-bit units); PnP-level ones
// keep retrieval and matching fixed and perturb only the 2D-3D correspondences (Gaussian noise of
// the query 2D coordinates in pixels of the original image; a fraction of the query coordinates
// permuted among themselves while their 3D points stay, i.e. deliberately wrong pairings).
#pragma once

#include <cstdint>
#include <list>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "data/db/database.h"
#include "data/geo/attitude.h"
#include "data/geo/camera.h"
#include "data/geo/geodesy.h"
#include "infer/localize/features.h"
#include "infer/retrieval/ann.h"
#include "infer/retrieval/index.h"
#include "infer/verify/verify.h"

namespace rim::localize {

struct LocalizeOptions {
  int top_k = 5;  // candidates retrieved and re-ranked (the paper's Top-5)
  // Views kept in the retrieval list (>= top_k; the first top_k are matched and re-ranked, the
  // rest keep their retrieval order after them) so that retrieval Recall@10 is measured with
  // Top-5 re-ranking, as the paper's tables report it. 0: top_k.
  int retrieval_depth = 10;
  verify::FundamentalOptions fundamental;  // USAC-MAGSAC, 8 px, 0.999
  verify::PnpOptions pnp;                  // RANSAC-PnP (8 px) + LM refinement
  // > 0: fundamental.threshold_px and pnp.reprojection_px are pixels of the query resized so that
  // its longer side is this many pixels, and scale to each query's size (the paper's 8 px at 322:
  // 5.57 px on a 224 x 168 query). 0: they are pixels of the query image as given.
  double threshold_side = verify::kPaperQuerySidePx;
  // Gate: a Top-1 with fewer fundamental inliers gets no pose. 0 (default): no gate, always solve.
  int min_verified_inliers = 0;
  // Robustness switches (see above); all off by default.
  double occlusion_fraction = 0;   // in [0, 1)
  double rgb_noise_sigma = 0;      // 8-bit units
  double coord_noise_px = 0;       // query 2D coordinate noise at PnP, pixels
  double wrong_pair_fraction = 0;  // in [0, 1]
  uint64_t seed = 0;               // seeds the perturbations (per query: seed + query index)
  int coord_cache = 32;            // coordinate maps kept in memory (LRU)
  // Approximate Top-K (retrieval/ann.h): the HNSW graph file of `rim index --ann`; empty: exact.
  std::string ann_path;
  int ann_ef_search = 128;  // HNSW search list (>= top_k; larger: better recall)
  // Compare the content hash of every reference image with the index's before localizing (the
  // default compares size and modification time, hashing only when the time differs, and so
  // misses an image rewritten in place with both kept).
  bool verify_index = false;
  void Check() const;
};

struct Candidate {
  int64_t view = -1;  // row of the database manifest
  std::string id;
  int retrieval_rank = 0;  // 0-based rank by global descriptor
  float score = 0;         // inner product of the global descriptors
  bool verified = false;   // matched and verified (one of the first top_k)
  int matches = 0;         // descriptor matches
  int inliers = 0;         // USAC-MAGSAC inliers (0 when verification failed)
};

// Milliseconds per stage of one query.
struct StageTimes {
  double encode_ms = 0, retrieval_ms = 0, matching_ms = 0, verification_ms = 0, pnp_ms = 0;
  // The part of encode_ms spent resizing and normalising the image to the network input (and
  // moving it to the device): ImageFeatures::preprocess_ms.
  double preprocess_ms = 0;
  double total_ms() const {
    return encode_ms + retrieval_ms + matching_ms + verification_ms + pnp_ms;
  }
  // What the paper's latency protocol times (Section 4.5): encoding, gallery search, matching and
  // USAC-MAGSAC, without input preparation (resize) and without the final PnP.
  double paper_ms() const {
    return encode_ms - preprocess_ms + retrieval_ms + matching_ms + verification_ms;
  }
};

struct QueryResult {
  std::string id;
  std::string image;
  bool ok = false;                   // a pose was found
  std::string reason;                // why not, when !ok
  std::vector<Candidate> retrieved;  // by retrieval rank
  std::vector<Candidate> reranked;   // by inliers (the first is the one PnP used)
  int verified_inliers = 0;          // fundamental inliers of the re-ranked Top-1
  bool pnp_ran = false;              // PnP was called (not gated, coordinates available)
  int correspondences = 0;           // 2D-3D pairs given to PnP
  int pnp_inliers = 0;               // RANSAC-PnP inliers (also when PnP gave no pose)
  // pnp_inliers / correspondences (0 without correspondences).
  double pnp_inlier_ratio() const {
    return correspondences > 0 ? double(pnp_inliers) / correspondences : 0.0;
  }
  double reprojection_rmse_px = 0;
  double reprojection_median_px = 0;
  // Bounding box of the PnP inliers' query points / image area (when ok): their spatial spread.
  double inlier_bbox_fraction = 0;
  // Set by a calibrated run (rim localize --calibration, infer/localize/confidence.h): the
  // probability that the pose is within the calibration's target error (0 without a pose), and
  // with --min-confidence whether it reaches it. Written on the JSON line only when set.
  std::optional<double> confidence;
  std::optional<bool> accepted;
  Rigid3d ecef_from_cam;  // the pose (when ok)
  Geodetic position;
  YawPitchRoll attitude;
  StageTimes times;
  std::optional<Rigid3d> ground_truth;  // ecef_from_cam of the query set, when known
};

class Localizer {
 public:
  Localizer(FeatureBackend& backend, const ReferenceDb& db, const retrieval::DatabaseIndex& index,
            const LocalizeOptions& options);
  // Reads the image (a failure is reported, not thrown). An image whose size is not `camera`'s
  // (the size its queries.csv row declares) is a failed query naming both sizes, not rescaled.
  QueryResult Localize(const std::string& id, const std::string& image_path,
                       const PinholeCamera& camera, int64_t query_index = 0);
  // From a decoded RGB image (3, H, W) in [0, 1]; `camera` is scaled to the image's size.
  QueryResult LocalizeImage(const std::string& id, const at::Tensor& rgb,
                            const PinholeCamera& camera, int64_t query_index = 0);
  const LocalizeOptions& options() const { return options_; }
  void set_top_k(int k) { options_.top_k = k; }
  void set_retrieval_depth(int depth) { options_.retrieval_depth = depth; }

 private:
  const CoordinateMap& Coordinates(int64_t view);

  FeatureBackend& backend_;
  const ReferenceDb& db_;
  const retrieval::DatabaseIndex& index_;
  std::optional<retrieval::AnnIndex> ann_;  // when options.ann_path is set
  LocalizeOptions options_;
  std::list<std::pair<int64_t, CoordinateMap>> cache_;  // most recent first
};

// The image-level perturbations on (3, H, W) RGB in [0, 1].
at::Tensor OccludeCentre(const at::Tensor& rgb, double fraction);
at::Tensor AddRgbNoise(const at::Tensor& rgb, double sigma_8bit, uint64_t seed);

// One JSON object (one line) per query: pose (ECEF position, quaternion ecef_from_cam, lat/lon/h,
// yaw/pitch/roll), candidates, the Top-1's fundamental inliers, PnP correspondences, inliers and
// inlier ratio, reprojection error, stage times (with the network-input preparation the paper's
// latency protocol leaves out), failure reason; with a confidence set, "confidence", "accepted"
// (when set) and pnp.inlier_bbox_fraction.
std::string ToJsonLine(const QueryResult& r);
QueryResult FromJsonLine(const std::string& line);

}  // namespace rim::localize
