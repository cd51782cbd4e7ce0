// The matching benchmark: the local branch of each backend isolated from retrieval, on view pairs
// with exact ground truth (`rim pairs`: coordinate maps give every pixel's 3D point, so where a
// keypoint of A is seen in B is known, with occlusion). Per backend (sift, separate = the
// teacher's detector + descriptor, rim = the distilled student on the retriever's tokens), over
// all pairs, with the matcher and verifier localization uses (FeatureBackend::Match, USAC-MAGSAC
// at the localizer's threshold):
//   repeatability@t  keypoints of A visible in B with a keypoint of B within t px of their
//                    ground-truth warp (and B -> A), over the visible keypoints, pooled;
//   correct@t        matches (i, j) whose A keypoint is visible in B and warps within t px of
//                    keypoint j; precision@t = correct@t / matches (pooled over pairs);
//   inliers          USAC-MAGSAC fundamental-matrix inliers of the matches (0 below 8 matches);
//   pose AUC@5/10/20 the MegaDepth-1500 protocol of SuperGlue / LoFTR / DeDoDe / LightGlue: the
//                    essential matrix from the matches (intrinsics of both views, RANSAC at
//                    `pose_px` / mean focal, confidence 0.99999), the relative pose by cheirality,
//                    error = max(rotation angle, translation-direction angle) in degrees (90
//                    when no pose), AUC of the recall-vs-error curve up to each threshold.
#pragma once

#include <map>
#include <string>
#include <vector>

#include "data/db/pairs.h"
#include "infer/localize/features.h"
#include "infer/verify/verify.h"

namespace rim::localize {

struct MatchingEvalOptions {
  std::vector<double> pixel_thresholds = {1, 3, 5};
  std::vector<double> pose_thresholds_deg = {5, 10, 20};
  double ransac_px = 8.0;  // USAC-MAGSAC (the localizer's re-ranking threshold, the paper's 8 px)
  // As the localizer's: ransac_px is in pixels of image A resized to this longer side (the paper's
  // 322) and scales to its size; 0: pixels of the image as given.
  double threshold_side = verify::kPaperQuerySidePx;
  double pose_px = 0.5;  // essential-matrix RANSAC threshold (MegaDepth-1500: 0.5 px)
  bool progress = true;
  void Check() const;
};

struct MatchingMetrics {
  std::string backend;
  int64_t pairs = 0;
  double keypoints = 0;                    // mean per image
  double matches = 0;                      // mean per pair
  std::map<double, double> repeatability;  // by threshold (px)
  std::map<double, double> correct;        // mean correct matches per pair, by threshold
  std::map<double, double> precision;      // pooled, by threshold
  double inliers = 0;                      // mean USAC-MAGSAC inliers per pair
  std::map<double, double> pose_auc;       // by threshold (degrees), in [0, 1]
  std::vector<double> pose_errors_deg;     // per pair (90 when no pose)
  std::vector<double> correct_per_pair;    // at the middle pixel threshold
};

// One pair's features and ground truth, for the visualisation.
struct PairMatches {
  std::string image_a, image_b;
  std::vector<Eigen::Vector2d> kp_a, kp_b;  // matched keypoints (image coordinates)
  std::vector<uint8_t> correct;             // at the middle pixel threshold
};

// Metrics of `backend` on the pairs. `example` (may be null) receives the first pair's matches.
MatchingMetrics EvaluateMatching(FeatureBackend& backend, const std::string& name,
                                 const std::vector<PairRow>& pairs,
                                 const MatchingEvalOptions& options,
                                 PairMatches* example = nullptr);

// AUC of the recall curve of `errors` up to each threshold (SuperGlue's pose_auc), in [0, 1].
std::map<double, double> PoseAuc(std::vector<double> errors, const std::vector<double>& thresholds);

// Rotation and translation-direction errors (degrees) of an estimated relative pose
// (cam_b_from_cam_a: R, t up to scale) against the ground truth.
std::pair<double, double> RelativePoseError(const Eigen::Matrix3d& r_est,
                                            const Eigen::Vector3d& t_est,
                                            const Eigen::Matrix3d& r_gt,
                                            const Eigen::Vector3d& t_gt);

// Relative pose cam_b_from_cam_a (R, unit t) from matches through the essential matrix; false
// when there are fewer than 5 matches or no pose.
bool EstimateRelativePose(const std::vector<Eigen::Vector2d>& a,
                          const std::vector<Eigen::Vector2d>& b, const PinholeCamera& cam_a,
                          const PinholeCamera& cam_b, double threshold_px, Eigen::Matrix3d* r,
                          Eigen::Vector3d* t);

// report.json, report.md and precision.png / matches_<backend>.png in `dir`.
void WriteMatchingReport(const std::vector<MatchingMetrics>& metrics,
                         const std::vector<PairMatches>& examples,
                         const MatchingEvalOptions& options, const std::string& dir);
std::string MatchingMarkdown(const std::vector<MatchingMetrics>& metrics,
                             const MatchingEvalOptions& options);

}  // namespace rim::localize
