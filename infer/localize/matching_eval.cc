#include "infer/localize/matching_eval.h"

#include <torch/torch.h>

#include <opencv2/calib3d.hpp>
#include <opencv2/core.hpp>
#include <opencv2/core/eigen.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <filesystem>
#include <limits>
#include <nlohmann/json.hpp>
#include <spdlog/spdlog.h>
#include <sstream>

#include "data/core/check.h"
#include "data/core/fs.h"
#include "data/core/progress.h"
#include "data/db/coord_map.h"
#include "data/db/correspondence.h"
#include "infer/core/image.h"
#include "infer/eval/plots.h"
#include "infer/verify/verify.h"

namespace rim::localize {
namespace {

constexpr double kNoPoseDeg = 90.0;

std::vector<Eigen::Vector2d> ToPoints(const at::Tensor& kp) {
  std::vector<Eigen::Vector2d> out;
  if (!kp.defined() || kp.numel() == 0) return out;
  const at::Tensor c = kp.to(torch::kCPU, torch::kDouble).contiguous();
  auto a = c.accessor<double, 2>();
  out.reserve(size_t(c.size(0)));
  for (int64_t i = 0; i < c.size(0); ++i) out.emplace_back(a[i][0], a[i][1]);
  return out;
}

// The geometry of a view at the size of its image (the coordinate map may be rendered at
// another resolution; the camera is scaled as for a resized image).
ViewGeometry GeometryAt(const std::string& coords, int width, int height) {
  const CoordinateMap map = CoordinateMap::Read(coords);
  if (map.width() == width && map.height() == height) return ViewGeometry::FromCoordinateMap(map);
  return ViewGeometry::FromCoordinateMap(map, width, height);
}

// For each point, the distance (px) to the nearest of `others` (+inf when none).
std::vector<double> NearestDistances(const std::vector<Eigen::Vector2d>& points,
                                     const std::vector<Eigen::Vector2d>& others) {
  std::vector<double> d(points.size(), std::numeric_limits<double>::infinity());
  for (size_t i = 0; i < points.size(); ++i) {
    for (const auto& o : others) d[i] = std::min(d[i], (points[i] - o).squaredNorm());
    d[i] = std::sqrt(d[i]);
  }
  return d;
}

struct Accumulator {
  std::map<double, int64_t> repeat_hits, correct;
  int64_t repeat_total = 0, matches = 0, keypoints = 0, images = 0;
  double inliers = 0;
};

}  // namespace

void MatchingEvalOptions::Check() const {
  RIM_CHECK(!pixel_thresholds.empty() && !pose_thresholds_deg.empty())
      << "matching benchmark: empty thresholds";
  for (double t : pixel_thresholds)
    RIM_CHECK(t > 0 && std::isfinite(t)) << "pixel threshold must be positive, got " << t;
  for (double t : pose_thresholds_deg)
    RIM_CHECK(t > 0 && t <= 180) << "pose threshold must be in (0, 180], got " << t;
  RIM_CHECK(ransac_px > 0 && pose_px > 0) << "RANSAC thresholds must be positive";
  RIM_CHECK(threshold_side >= 0) << "threshold side must be 0 (image pixels) or positive, got "
                                 << threshold_side;
}

std::map<double, double> PoseAuc(std::vector<double> errors,
                                 const std::vector<double>& thresholds) {
  std::map<double, double> out;
  std::sort(errors.begin(), errors.end());
  const size_t n = errors.size();
  for (double t : thresholds) {
    if (n == 0) {
      out[t] = 0;
      continue;
    }
    // Recall curve: (0, 0), (e_1, 1/n), ..., (e_k, k/n) for e_k < t, then flat to t.
    double area = 0, prev_e = 0, prev_r = 0;
    for (size_t k = 0; k < n && errors[k] < t; ++k) {
      const double r = double(k + 1) / double(n);
      area += (errors[k] - prev_e) * (prev_r + r) / 2;
      prev_e = errors[k];
      prev_r = r;
    }
    area += (t - prev_e) * prev_r;
    out[t] = area / t;
  }
  return out;
}

std::pair<double, double> RelativePoseError(const Eigen::Matrix3d& r_est,
                                            const Eigen::Vector3d& t_est,
                                            const Eigen::Matrix3d& r_gt,
                                            const Eigen::Vector3d& t_gt) {
  const double kDeg = 180.0 / M_PI;
  const Eigen::Matrix3d d = r_est.transpose() * r_gt;
  const double c = std::clamp((d.trace() - 1) / 2, -1.0, 1.0);
  const double r_err = std::acos(c) * kDeg;
  double t_err = kNoPoseDeg;
  const double n = t_est.norm() * t_gt.norm();
  if (n > 0) {
    t_err = std::acos(std::clamp(t_est.dot(t_gt) / n, -1.0, 1.0)) * kDeg;
    t_err = std::min(t_err, 180 - t_err);  // the essential matrix fixes t up to sign
  }
  return {r_err, t_err};
}

bool EstimateRelativePose(const std::vector<Eigen::Vector2d>& a,
                          const std::vector<Eigen::Vector2d>& b, const PinholeCamera& cam_a,
                          const PinholeCamera& cam_b, double threshold_px, Eigen::Matrix3d* r,
                          Eigen::Vector3d* t) {
  if (a.size() < 5 || a.size() != b.size()) return false;
  // Normalised image coordinates (K^-1 x) with the pixel-centre convention of camera.h.
  std::vector<cv::Point2d> na, nb;
  for (size_t i = 0; i < a.size(); ++i) {
    na.emplace_back((a[i].x() - cam_a.cx) / cam_a.fx, (a[i].y() - cam_a.cy) / cam_a.fy);
    nb.emplace_back((b[i].x() - cam_b.cx) / cam_b.fx, (b[i].y() - cam_b.cy) / cam_b.fy);
  }
  const double focal = (cam_a.fx + cam_a.fy + cam_b.fx + cam_b.fy) / 4;
  cv::Mat mask;
  cv::Mat e;
  try {
    e = cv::findEssentialMat(na, nb, cv::Mat::eye(3, 3, CV_64F), cv::RANSAC, 0.99999,
                             threshold_px / focal, mask);
  } catch (const cv::Exception&) {
    return false;
  }
  if (e.empty()) return false;
  // findEssentialMat may stack several 3x3 solutions: keep the one most points agree with.
  int best = -1;
  for (int k = 0; k + 3 <= e.rows; k += 3) {
    cv::Mat rk, tk, m = mask.clone();
    const int good =
        cv::recoverPose(e.rowRange(k, k + 3), na, nb, cv::Mat::eye(3, 3, CV_64F), rk, tk, 1e9, m);
    if (good > best) {
      best = good;
      Eigen::Matrix3d re;
      Eigen::Vector3d te;
      cv::cv2eigen(rk, re);
      cv::cv2eigen(tk, te);
      *r = re;
      *t = te;
    }
  }
  return best > 0;
}

MatchingMetrics EvaluateMatching(FeatureBackend& backend, const std::string& name,
                                 const std::vector<PairRow>& pairs,
                                 const MatchingEvalOptions& options, PairMatches* example) {
  options.Check();
  RIM_CHECK(!pairs.empty()) << "matching benchmark: no pairs";
  const double mid = options.pixel_thresholds[options.pixel_thresholds.size() / 2];
  MatchingMetrics m;
  m.backend = name;
  Accumulator acc;
  ProgressBar bar("matching " + name, int64_t(pairs.size()), options.progress);
  for (size_t p = 0; p < pairs.size(); ++p) {
    const PairRow& row = pairs[p];
    const at::Tensor rgb_a = ReadImageRgb(row.image_a), rgb_b = ReadImageRgb(row.image_b);
    const ImageFeatures fa = backend.Extract(rgb_a), fb = backend.Extract(rgb_b);
    const ViewGeometry ga = GeometryAt(row.coords_a, int(rgb_a.size(2)), int(rgb_a.size(1)));
    const ViewGeometry gb = GeometryAt(row.coords_b, int(rgb_b.size(2)), int(rgb_b.size(1)));
    const std::vector<Eigen::Vector2d> ka = ToPoints(fa.keypoints), kb = ToPoints(fb.keypoints);
    acc.keypoints += int64_t(ka.size() + kb.size());
    acc.images += 2;
    // Ground-truth warps both ways.
    std::vector<Eigen::Vector2d> wa, wb;
    const std::vector<uint8_t> va = WarpPoints(ga, gb, ka, &wa);
    const std::vector<uint8_t> vb = WarpPoints(gb, ga, kb, &wb);
    // Repeatability (both directions, pooled).
    for (const auto& [kps, warp, vis, other] :
         {std::tuple{&ka, &wa, &va, &kb}, std::tuple{&kb, &wb, &vb, &ka}}) {
      std::vector<Eigen::Vector2d> visible;
      for (size_t i = 0; i < kps->size(); ++i) {
        if ((*vis)[i]) visible.push_back((*warp)[i]);
      }
      const std::vector<double> d = NearestDistances(visible, *other);
      acc.repeat_total += int64_t(visible.size());
      for (double t : options.pixel_thresholds) {
        acc.repeat_hits[t] += std::count_if(d.begin(), d.end(), [t](double x) { return x <= t; });
      }
    }
    // Matches with the backend's own matcher, as localization matches.
    retrieval::ViewFeatures vfb{fb.keypoints, fb.scores, fb.descriptors};
    const MatchPairs mp = backend.Match(fa, vfb);
    // The query points localization verifies with (refined when the backend refines), warped.
    const std::vector<Eigen::Vector2d> pa = MatchedQueryPoints(fa, fb.descriptors, mp);
    std::vector<Eigen::Vector2d> pb, wpa;
    const std::vector<uint8_t> vpa = WarpPoints(ga, gb, pa, &wpa);
    std::vector<uint8_t> ok_mid;
    std::map<double, int64_t> pair_correct;
    for (size_t k = 0; k < mp.size(); ++k) {
      const int j = mp[k].second;
      pb.push_back(kb[size_t(j)]);
      const double err =
          vpa[k] ? (wpa[k] - kb[size_t(j)]).norm() : std::numeric_limits<double>::infinity();
      for (double t : options.pixel_thresholds) pair_correct[t] += err <= t;
      ok_mid.push_back(err <= mid);
    }
    acc.matches += int64_t(mp.size());
    for (double t : options.pixel_thresholds) acc.correct[t] += pair_correct[t];
    m.correct_per_pair.push_back(double(pair_correct[mid]));
    verify::FundamentalOptions fo;
    fo.threshold_px = verify::ScaledThresholdPx(options.ransac_px, ga.camera.width,
                                                ga.camera.height, options.threshold_side);
    const verify::FundamentalResult f = verify::VerifyFundamental(pa, pb, fo);
    acc.inliers += f.ok ? f.inliers : 0;
    // Relative pose cam_b_from_cam_a.
    const Rigid3d gt = gb.ecef_from_cam.Inverse() * ga.ecef_from_cam;
    Eigen::Matrix3d r;
    Eigen::Vector3d t;
    double err = kNoPoseDeg;
    if (EstimateRelativePose(pa, pb, ga.camera, gb.camera, options.pose_px, &r, &t)) {
      const auto [er, et] = RelativePoseError(r, t, gt.RotationMatrix(), gt.translation);
      err = std::max(er, et);
    }
    m.pose_errors_deg.push_back(err);
    if (example && p == 0) {
      example->image_a = row.image_a;
      example->image_b = row.image_b;
      example->kp_a = pa;
      example->kp_b = pb;
      example->correct = ok_mid;
    }
    bar.Update(1);
  }
  bar.Finish();
  m.pairs = int64_t(pairs.size());
  m.keypoints = acc.images ? double(acc.keypoints) / double(acc.images) : 0;
  m.matches = double(acc.matches) / double(m.pairs);
  m.inliers = acc.inliers / double(m.pairs);
  for (double t : options.pixel_thresholds) {
    m.repeatability[t] =
        acc.repeat_total ? double(acc.repeat_hits[t]) / double(acc.repeat_total) : 0;
    m.correct[t] = double(acc.correct[t]) / double(m.pairs);
    m.precision[t] = acc.matches ? double(acc.correct[t]) / double(acc.matches) : 0;
  }
  m.pose_auc = PoseAuc(m.pose_errors_deg, options.pose_thresholds_deg);
  return m;
}

namespace {

std::string Key(double v) {
  std::ostringstream s;
  s << v;
  return s.str();
}

void DrawMatches(const PairMatches& e, const std::string& title, const std::string& path) {
  cv::Mat a = cv::imread(e.image_a, cv::IMREAD_COLOR), b = cv::imread(e.image_b, cv::IMREAD_COLOR);
  RIM_CHECK(!a.empty() && !b.empty()) << "cannot read " << e.image_a << " or " << e.image_b;
  const int scale = std::max(1, 1000 / std::max(1, a.cols + b.cols));  // small images drawn larger
  cv::resize(a, a, {}, scale, scale, cv::INTER_NEAREST);
  cv::resize(b, b, {}, scale, scale, cv::INTER_NEAREST);
  const int header = 28;
  cv::Mat canvas(std::max(a.rows, b.rows) + header, a.cols + b.cols, CV_8UC3,
                 cv::Scalar(255, 255, 255));
  a.copyTo(canvas(cv::Rect(0, header, a.cols, a.rows)));
  b.copyTo(canvas(cv::Rect(a.cols, header, b.cols, b.rows)));
  int good = 0;
  for (size_t k = 0; k < e.kp_a.size(); ++k) {
    const cv::Point2d pa(e.kp_a[k].x() * scale, e.kp_a[k].y() * scale + header);
    const cv::Point2d pb(e.kp_b[k].x() * scale + a.cols, e.kp_b[k].y() * scale + header);
    const cv::Scalar c = e.correct[k] ? cv::Scalar(40, 180, 40) : cv::Scalar(40, 40, 220);
    good += e.correct[k];
    cv::line(canvas, pa, pb, c, 1, cv::LINE_AA);
    cv::circle(canvas, pa, 2, c, -1, cv::LINE_AA);
    cv::circle(canvas, pb, 2, c, -1, cv::LINE_AA);
  }
  const std::string text =
      title + ": " + std::to_string(good) + " correct (green) of " + std::to_string(e.kp_a.size());
  cv::putText(canvas, text, {6, 19}, cv::FONT_HERSHEY_SIMPLEX, 0.5, cv::Scalar(0, 0, 0), 1,
              cv::LINE_AA);
  RIM_CHECK(cv::imwrite(path, canvas)) << "cannot write " << path;
}

}  // namespace

std::string MatchingMarkdown(const std::vector<MatchingMetrics>& metrics,
                             const MatchingEvalOptions& o) {
  std::ostringstream s;
  s << "| method | pairs | keypoints | matches |";
  for (double t : o.pixel_thresholds) s << " rep@" << t << "px |";
  for (double t : o.pixel_thresholds) s << " correct@" << t << "px |";
  for (double t : o.pixel_thresholds) s << " prec@" << t << "px |";
  s << " MAGSAC inliers |";
  for (double t : o.pose_thresholds_deg) s << " AUC@" << t << "° |";
  s << "\n|---|---|---|---|";
  for (size_t k = 0; k < 3 * o.pixel_thresholds.size() + 1 + o.pose_thresholds_deg.size(); ++k)
    s << "---|";
  s << "\n";
  char buf[64];
  auto f = [&](double v, const char* fmt) {
    std::snprintf(buf, sizeof buf, fmt, v);
    return std::string(buf);
  };
  for (const auto& m : metrics) {
    s << "| " << m.backend << " | " << m.pairs << " | " << f(m.keypoints, "%.0f") << " | "
      << f(m.matches, "%.1f") << " |";
    for (double t : o.pixel_thresholds) s << " " << f(m.repeatability.at(t), "%.3f") << " |";
    for (double t : o.pixel_thresholds) s << " " << f(m.correct.at(t), "%.1f") << " |";
    for (double t : o.pixel_thresholds) s << " " << f(m.precision.at(t), "%.3f") << " |";
    s << " " << f(m.inliers, "%.1f") << " |";
    for (double t : o.pose_thresholds_deg) s << " " << f(100 * m.pose_auc.at(t), "%.1f") << " |";
    s << "\n";
  }
  s << "\nPose AUC in %. Matches with each backend's own matcher (as in localization); USAC-MAGSAC "
       "at "
    << o.ransac_px << " px"
    << (o.threshold_side > 0 ? " at " + f(o.threshold_side, "%g") + " px (scaled to the image)"
                             : "")
    << "; relative pose from the essential matrix (RANSAC " << o.pose_px << " px).\n";
  return s.str();
}

void WriteMatchingReport(const std::vector<MatchingMetrics>& metrics,
                         const std::vector<PairMatches>& examples, const MatchingEvalOptions& o,
                         const std::string& dir) {
  std::filesystem::create_directories(dir);
  nlohmann::json j = nlohmann::json::object();
  j["options"] = {{"pixel_thresholds", o.pixel_thresholds},
                  {"pose_thresholds_deg", o.pose_thresholds_deg},
                  {"ransac_px", o.ransac_px},
                  {"threshold_side", o.threshold_side},
                  {"pose_px", o.pose_px}};
  for (const auto& m : metrics) {
    nlohmann::json b = {{"pairs", m.pairs},
                        {"keypoints", m.keypoints},
                        {"matches", m.matches},
                        {"inliers", m.inliers},
                        {"pose_errors_deg", m.pose_errors_deg},
                        {"correct_per_pair", m.correct_per_pair}};
    for (double t : o.pixel_thresholds) {
      b["repeatability"][Key(t)] = m.repeatability.at(t);
      b["correct"][Key(t)] = m.correct.at(t);
      b["precision"][Key(t)] = m.precision.at(t);
    }
    for (double t : o.pose_thresholds_deg) b["pose_auc"][Key(t)] = m.pose_auc.at(t);
    j["backends"][m.backend] = b;
  }
  WriteFileAtomic(dir + "/report.json", j.dump(2) + "\n");
  WriteFileAtomic(dir + "/report.md", MatchingMarkdown(metrics, o));
  // Precision vs threshold, one line per backend (gnuplot; the script is kept beside the PNG).
  std::ostringstream gp;
  gp << "set terminal pngcairo size 900,560 font 'sans,11'\nset output '" << dir
     << "/precision.png'\n"
     << "set title 'Matching precision vs correctness threshold (ground-truth pairs)'\n"
     << "set xlabel 'threshold (px)'\nset ylabel 'precision (%)'\nset yrange [0:100]\nset grid\n"
     << "set key top left\nset xtics (";
  for (size_t i = 0; i < o.pixel_thresholds.size(); ++i)
    gp << (i ? ", " : "") << o.pixel_thresholds[i];
  gp << ")\nplot ";
  for (size_t k = 0; k < metrics.size(); ++k) {
    gp << (k ? ", " : "") << "'-' using 1:2 with linespoints lw 2 pt 7 title '"
       << metrics[k].backend << "'";
  }
  gp << "\n";
  for (const auto& m : metrics) {
    for (double t : o.pixel_thresholds) gp << t << " " << 100 * m.precision.at(t) << "\n";
    gp << "e\n";
  }
  std::filesystem::create_directories(dir + "/figures");
  WriteFileAtomic(dir + "/figures/precision.gp", gp.str());
  if (eval::GnuplotAvailable()) {
    eval::RunGnuplot(dir + "/figures/precision.gp");
  } else {
    spdlog::warn("gnuplot is missing (Debian package gnuplot-nox): {}/precision.png not drawn",
                 dir);
  }
  for (size_t k = 0; k < examples.size() && k < metrics.size(); ++k) {
    if (!examples[k].image_a.empty())
      DrawMatches(examples[k], metrics[k].backend, dir + "/matches_" + metrics[k].backend + ".png");
  }
}

}  // namespace rim::localize
