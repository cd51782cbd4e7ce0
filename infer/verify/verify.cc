#include "infer/verify/verify.h"

#include <opencv2/calib3d.hpp>
#include <opencv2/core.hpp>

#include <algorithm>
#include <cmath>
#include <limits>

#include "data/core/check.h"

namespace rim::verify {
namespace {

bool AllFinite(const std::vector<Eigen::Vector2d>& p) {
  return std::all_of(p.begin(), p.end(), [](const Eigen::Vector2d& x) { return x.allFinite(); });
}

std::vector<cv::Point2d> ToCv(const std::vector<Eigen::Vector2d>& p) {
  std::vector<cv::Point2d> out(p.size());
  for (size_t i = 0; i < p.size(); ++i) out[i] = {p[i].x(), p[i].y()};
  return out;
}

}  // namespace

double ScaledThresholdPx(double threshold_px, int width, int height, double reference_side) {
  if (reference_side <= 0) return threshold_px;
  RIM_CHECK(width > 0 && height > 0)
      << "threshold scaling: image size " << width << " x " << height;
  return threshold_px * double(std::max(width, height)) / reference_side;
}

void FundamentalOptions::Check() const {
  RIM_CHECK(threshold_px > 0 && std::isfinite(threshold_px))
      << "fundamental: threshold must be positive, got " << threshold_px;
  RIM_CHECK(confidence > 0 && confidence < 1)
      << "fundamental: confidence must be in (0, 1), got " << confidence;
  RIM_CHECK_GT(max_iters, 0) << "fundamental: max_iters must be positive";
}

void PnpOptions::Check() const {
  RIM_CHECK(reprojection_px > 0 && std::isfinite(reprojection_px))
      << "pnp: reprojection threshold must be positive, got " << reprojection_px;
  RIM_CHECK(confidence > 0 && confidence < 1)
      << "pnp: confidence must be in (0, 1), got " << confidence;
  RIM_CHECK_GT(max_iters, 0) << "pnp: max_iters must be positive";
  RIM_CHECK_GE(min_points, 4) << "pnp: min_points must be at least 4";
  RIM_CHECK_GE(min_inliers, 4) << "pnp: min_inliers must be at least 4";
}

FundamentalResult VerifyFundamental(const std::vector<Eigen::Vector2d>& points_a,
                                    const std::vector<Eigen::Vector2d>& points_b,
                                    const FundamentalOptions& options) {
  options.Check();
  RIM_CHECK_EQ(points_a.size(), points_b.size())
      << "fundamental: " << points_a.size() << " points in A but " << points_b.size() << " in B";
  FundamentalResult r;
  r.inlier_mask.assign(points_a.size(), 0);
  if (points_a.size() < 8) {
    r.reason = "too few matches (" + std::to_string(points_a.size()) + " < 8)";
    return r;
  }
  if (!AllFinite(points_a) || !AllFinite(points_b)) {
    r.reason = "non-finite match coordinates";
    return r;
  }
  cv::Mat mask;
  cv::Mat F;
  try {
    F = cv::findFundamentalMat(ToCv(points_a), ToCv(points_b), cv::USAC_MAGSAC,
                               options.threshold_px, options.confidence, options.max_iters, mask);
  } catch (const cv::Exception& e) {
    r.reason = std::string("USAC-MAGSAC failed: ") + e.what();
    return r;
  }
  if (F.empty() || F.rows != 3 || F.cols != 3 || mask.empty()) {
    r.reason = "no fundamental matrix (degenerate matches)";
    return r;
  }
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) r.F(i, j) = F.at<double>(i, j);
  for (size_t i = 0; i < points_a.size(); ++i) {
    r.inlier_mask[i] = mask.at<uchar>(static_cast<int>(i)) ? 1 : 0;
    r.inliers += r.inlier_mask[i];
  }
  r.ok = true;
  return r;
}

namespace {

double ReprojectionError(const Rigid3d& cam_from_area, const PinholeCamera& camera,
                         const Eigen::Vector3d& point_in_area, const Eigen::Vector2d& uv) {
  const Eigen::Vector3d p = cam_from_area * point_in_area;
  if (!(p.z() > 0)) return std::numeric_limits<double>::infinity();
  return (camera.Project(p) - uv).norm();
}

}  // namespace

PnpResult SolvePnp(const std::vector<Eigen::Vector2d>& uv,
                   const std::vector<Eigen::Vector3d>& points_in_area, const PinholeCamera& camera,
                   const Eigen::Vector3d& origin_ecef, const PnpOptions& options) {
  options.Check();
  camera.Check();
  RIM_CHECK_EQ(uv.size(), points_in_area.size())
      << "pnp: " << uv.size() << " image points but " << points_in_area.size() << " 3D points";
  PnpResult r;
  if (static_cast<int>(uv.size()) < options.min_points) {
    r.reason = "too few 2D-3D correspondences (" + std::to_string(uv.size()) + " < " +
               std::to_string(options.min_points) + ")";
    return r;
  }
  // Centre the points at their centroid (double) so the solver sees metre-scale coordinates.
  Eigen::Vector3d centroid = Eigen::Vector3d::Zero();
  for (const auto& x : points_in_area) {
    if (!x.allFinite()) {
      r.reason = "non-finite 3D point";
      return r;
    }
    centroid += x;
  }
  if (!AllFinite(uv)) {
    r.reason = "non-finite image point";
    return r;
  }
  centroid /= static_cast<double>(points_in_area.size());
  std::vector<cv::Point3d> object(points_in_area.size());
  for (size_t i = 0; i < points_in_area.size(); ++i) {
    const Eigen::Vector3d d = points_in_area[i] - centroid;
    object[i] = {d.x(), d.y(), d.z()};
  }
  const std::vector<cv::Point2d> image = ToCv(uv);
  const Eigen::Matrix3d k = camera.K();
  cv::Mat K = (cv::Mat_<double>(3, 3) << k(0, 0), k(0, 1), k(0, 2), k(1, 0), k(1, 1), k(1, 2),
               k(2, 0), k(2, 1), k(2, 2));
  cv::Mat rvec, tvec;
  std::vector<int> inliers;
  bool found = false;
  try {
    found = cv::solvePnPRansac(object, image, K, cv::noArray(), rvec, tvec, false,
                               options.max_iters, static_cast<float>(options.reprojection_px),
                               options.confidence, inliers, cv::SOLVEPNP_EPNP);
  } catch (const cv::Exception& e) {
    r.reason = std::string("RANSAC-PnP failed: ") + e.what();
    return r;
  }
  if (!found || rvec.empty() || tvec.empty()) {
    r.reason = "RANSAC-PnP found no pose";
    return r;
  }
  if (static_cast<int>(inliers.size()) < options.min_inliers) {
    r.reason = "too few PnP inliers (" + std::to_string(inliers.size()) + " < " +
               std::to_string(options.min_inliers) + ")";
    return r;
  }
  if (options.refine) {
    std::vector<cv::Point3d> obj_in;
    std::vector<cv::Point2d> img_in;
    for (int i : inliers) {
      obj_in.push_back(object[i]);
      img_in.push_back(image[i]);
    }
    try {
      cv::solvePnPRefineLM(obj_in, img_in, K, cv::noArray(), rvec, tvec);
    } catch (const cv::Exception& e) {
      r.reason = std::string("PnP refinement failed: ") + e.what();
      return r;
    }
  }
  cv::Mat rmat;
  cv::Rodrigues(rvec, rmat);
  Eigen::Matrix3d R;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) R(i, j) = rmat.at<double>(i, j);
  const Eigen::Vector3d t(tvec.at<double>(0), tvec.at<double>(1), tvec.at<double>(2));
  if (!R.allFinite() || !t.allFinite()) {
    r.reason = "PnP returned a non-finite pose";
    return r;
  }
  // p_cam = R (X_area - centroid) + t = R X_area + (t - R centroid); X_area = X_ecef - origin.
  r.cam_from_area = Rigid3d(R, t - R * centroid);
  r.cam_from_world = Rigid3d(R, r.cam_from_area.translation - R * origin_ecef);
  // Inliers under the final pose (the refined pose may move a few across the threshold).
  std::vector<double> errors;
  for (size_t i = 0; i < uv.size(); ++i) {
    const double e = ReprojectionError(r.cam_from_area, camera, points_in_area[i], uv[i]);
    if (e <= options.reprojection_px) {
      r.inlier_indices.push_back(static_cast<int>(i));
      errors.push_back(e);
    }
  }
  r.inliers = static_cast<int>(r.inlier_indices.size());
  if (r.inliers < options.min_inliers) {
    r.reason = "too few PnP inliers after refinement (" + std::to_string(r.inliers) + ")";
    return r;
  }
  double sq = 0;
  for (double e : errors) sq += e * e;
  r.rmse_px = std::sqrt(sq / errors.size());
  std::nth_element(errors.begin(), errors.begin() + errors.size() / 2, errors.end());
  r.median_error_px = errors[errors.size() / 2];
  r.ok = true;
  return r;
}

}  // namespace rim::verify
