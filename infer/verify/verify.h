// Geometric verification for localization (Section 3.5 of the RIM paper).
//
// Re-ranking: each retrieved candidate's query-reference matches are verified by a fundamental
// matrix estimated with OpenCV's USAC-MAGSAC (8 px threshold, confidence 0.999); the number of
// inliers is the candidate's re-ranking score.
//
// Pose: the Top-1 candidate's inlier matches are lifted through its coordinate map to 3D points
// (ECEF, given relative to the area origin in double so no absolute-ECEF float ever appears) and
// the camera pose is solved by RANSAC-PnP (Eq. 12), then refined by Levenberg-Marquardt on the
// inliers.
//
// Image coordinates follow data/geo/camera.h: continuous, pixel centres at (i + 0.5).
// Both functions report failure in the result (ok = false with a reason) instead of throwing for
// data-dependent failures (too few matches, degenerate geometry); bad options throw rim::Error.
#pragma once

#include <Eigen/Core>

#include <string>
#include <vector>

#include "data/geo/camera.h"
#include "data/geo/rigid3.h"

namespace rim::verify {

// The paper verifies at 8 px on queries resized to 322 x 322. A threshold given "at 322 px" is the
// same fraction of the image at another size: ScaledThresholdPx(8, 224, 168, 322) = 5.57 px.
inline constexpr double kPaperThresholdPx = 8.0;
inline constexpr double kPaperQuerySidePx = 322.0;
// threshold_px in pixels of an image whose longer side is reference_side, expressed in pixels of a
// width x height image; reference_side <= 0: threshold_px unchanged (already the image's pixels).
double ScaledThresholdPx(double threshold_px, int width, int height, double reference_side);

struct FundamentalOptions {
  double threshold_px = 8.0;  // USAC-MAGSAC inlier threshold (the paper's 8 px)
  double confidence = 0.999;  // RANSAC confidence in (0, 1)
  int max_iters = 10000;      // upper bound on USAC iterations
  void Check() const;
};

struct FundamentalResult {
  bool ok = false;                              // a fundamental matrix was found
  std::string reason;                           // why not, when !ok
  int inliers = 0;                              // 0 when !ok
  std::vector<uint8_t> inlier_mask;             // one entry per match (1 = inlier); all 0 when !ok
  Eigen::Matrix3d F = Eigen::Matrix3d::Zero();  // x_b^T F x_a = 0
};

// Fundamental-matrix verification of matches (points_a[i] <-> points_b[i]). Fewer than 8 matches,
// non-finite coordinates or a degenerate configuration give ok = false with the reason.
FundamentalResult VerifyFundamental(const std::vector<Eigen::Vector2d>& points_a,
                                    const std::vector<Eigen::Vector2d>& points_b,
                                    const FundamentalOptions& options = {});

struct PnpOptions {
  double reprojection_px = 8.0;  // RANSAC inlier threshold on the reprojection error
  double confidence = 0.9999;    // RANSAC confidence in (0, 1)
  int max_iters = 10000;         // RANSAC iterations
  int min_points = 6;            // fewer correspondences: failure "too few correspondences"
  int min_inliers = 6;           // fewer RANSAC inliers: failure "too few inliers"
  bool refine = true;            // Levenberg-Marquardt refinement on the inliers
  void Check() const;
};

struct PnpResult {
  bool ok = false;
  std::string reason;      // why there is no pose, when !ok
  Rigid3d cam_from_world;  // world = ECEF (absolute, double)
  Rigid3d cam_from_area;   // the same pose against area-relative points (X_ecef - origin)
  int inliers = 0;
  std::vector<int> inlier_indices;  // indices into the input correspondences
  double rmse_px = 0;               // reprojection RMSE over the inliers after refinement
  double median_error_px = 0;       // median reprojection error over the inliers
};

// RANSAC-PnP + refinement. points_in_area[i] = X_ecef - origin_ecef (ECEF axes, metres, double)
// seen at image coordinates uv[i] of `camera`. The returned cam_from_world maps absolute ECEF
// points to the camera: cam_from_world = cam_from_area * (X -> X - origin).
PnpResult SolvePnp(const std::vector<Eigen::Vector2d>& uv,
                   const std::vector<Eigen::Vector3d>& points_in_area, const PinholeCamera& camera,
                   const Eigen::Vector3d& origin_ecef, const PnpOptions& options = {});

}  // namespace rim::verify
