#include "infer/localize/localizer.h"

#include <ATen/CPUGeneratorImpl.h>
#include <torch/torch.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <nlohmann/json.hpp>
#include <numeric>
#include <random>

#include "data/core/check.h"
#include "infer/core/image.h"
#include "infer/localize/build_index.h"
#include "infer/retrieval/topk.h"

namespace rim::localize {
namespace {

using Clock = std::chrono::steady_clock;
double Ms(Clock::time_point a, Clock::time_point b) {
  return std::chrono::duration<double, std::milli>(b - a).count();
}

}  // namespace

void LocalizeOptions::Check() const {
  RIM_CHECK(top_k > 0) << "top_k must be positive, got " << top_k;
  RIM_CHECK(retrieval_depth >= 0) << "retrieval_depth must be >= 0, got " << retrieval_depth;
  RIM_CHECK(min_verified_inliers >= 0)
      << "min_verified_inliers must be >= 0, got " << min_verified_inliers;
  RIM_CHECK(occlusion_fraction >= 0 && occlusion_fraction < 1)
      << "occlusion fraction must be in [0, 1), got " << occlusion_fraction;
  RIM_CHECK(rgb_noise_sigma >= 0) << "RGB noise sigma must be >= 0, got " << rgb_noise_sigma;
  RIM_CHECK(coord_noise_px >= 0) << "coordinate noise must be >= 0, got " << coord_noise_px;
  RIM_CHECK(wrong_pair_fraction >= 0 && wrong_pair_fraction <= 1)
      << "wrong-pair fraction must be in [0, 1], got " << wrong_pair_fraction;
  RIM_CHECK(coord_cache > 0) << "coord_cache must be positive, got " << coord_cache;
  RIM_CHECK(ann_ef_search > 0) << "ann_ef_search must be positive, got " << ann_ef_search;
  RIM_CHECK(threshold_side >= 0 && std::isfinite(threshold_side))
      << "threshold side must be 0 (query pixels) or positive, got " << threshold_side;
  fundamental.Check();
  pnp.Check();
}

at::Tensor OccludeCentre(const at::Tensor& rgb, double fraction) {
  if (fraction <= 0) return rgb;
  RIM_CHECK(fraction < 1) << "occlusion fraction must be < 1, got " << fraction;
  at::Tensor out = rgb.clone();
  const int64_t h = rgb.size(1), w = rgb.size(2);
  const double s = std::sqrt(fraction);  // same aspect as the image: area = s^2 = fraction
  const int64_t oh = std::llround(h * s), ow = std::llround(w * s);
  const int64_t y0 = (h - oh) / 2, x0 = (w - ow) / 2;
  for (int c = 0; c < 3; ++c) out[c].narrow(0, y0, oh).narrow(1, x0, ow).fill_(kImageNetMean[c]);
  return out;
}

at::Tensor AddRgbNoise(const at::Tensor& rgb, double sigma_8bit, uint64_t seed) {
  if (sigma_8bit <= 0) return rgb;
  auto gen = at::detail::createCPUGenerator(seed);
  at::Tensor noise = at::normal(0.0, sigma_8bit / 255.0, rgb.sizes(), gen, rgb.options());
  return (rgb + noise).clamp(0, 1);
}

Localizer::Localizer(FeatureBackend& backend, const ReferenceDb& db,
                     const retrieval::DatabaseIndex& index, const LocalizeOptions& options)
    : backend_(backend), db_(db), index_(index), options_(options) {
  options_.Check();
  CheckIndexViews(index, db, options_.verify_index);  // count, ids per row, image contents
  RIM_CHECK(index.has_global()) << "the index has no global descriptors";
  if (!options_.ann_path.empty()) {
    ann_ = retrieval::AnnIndex::Load(options_.ann_path, index.size(), index.global().size(1));
    ann_->set_ef_search(
        std::max({options_.ann_ef_search, options_.top_k, options_.retrieval_depth}));
  }
}

const CoordinateMap& Localizer::Coordinates(int64_t view) {
  for (auto it = cache_.begin(); it != cache_.end(); ++it) {
    if (it->first == view) {
      cache_.splice(cache_.begin(), cache_, it);
      return cache_.front().second;
    }
  }
  CoordinateMap m = db_.LoadCoordinates(static_cast<size_t>(view));  // throws with the path
  cache_.emplace_front(view, std::move(m));
  while (static_cast<int>(cache_.size()) > options_.coord_cache) cache_.pop_back();
  return cache_.front().second;
}

QueryResult Localizer::Localize(const std::string& id, const std::string& image_path,
                                const PinholeCamera& camera, int64_t query_index) {
  at::Tensor rgb;
  try {
    rgb = ReadImageRgb(image_path);
  } catch (const Error& e) {
    QueryResult r;
    r.id = id;
    r.image = image_path;
    r.reason = std::string("unreadable image: ") + e.what();
    return r;
  }
  // The declared intrinsics belong to the declared size: a 640x480 row for a 64x48 file would
  // rescale them and move the pose by hundreds of metres (issue 30).
  if (rgb.size(2) != camera.width || rgb.size(1) != camera.height) {
    QueryResult r;
    r.id = id;
    r.image = image_path;
    r.reason = "image size mismatch: '" + image_path + "' is " + std::to_string(rgb.size(2)) + "x" +
               std::to_string(rgb.size(1)) + " but its row declares " +
               std::to_string(camera.width) + "x" + std::to_string(camera.height);
    return r;
  }
  QueryResult r = LocalizeImage(id, rgb, camera, query_index);
  r.image = image_path;
  return r;
}

QueryResult Localizer::LocalizeImage(const std::string& id, const at::Tensor& rgb_in,
                                     const PinholeCamera& camera_in, int64_t query_index) {
  QueryResult r;
  r.id = id;
  const int width = static_cast<int>(rgb_in.size(2)), height = static_cast<int>(rgb_in.size(1));
  PinholeCamera camera = camera_in;
  if (camera.width != width || camera.height != height) camera = camera.Scaled(width, height);
  const uint64_t seed = options_.seed * 1000003ull + static_cast<uint64_t>(query_index);
  at::Tensor rgb = OccludeCentre(rgb_in, options_.occlusion_fraction);
  rgb = AddRgbNoise(rgb, options_.rgb_noise_sigma, seed);
  verify::FundamentalOptions fundamental = options_.fundamental;
  verify::PnpOptions pnp_options = options_.pnp;
  fundamental.threshold_px =
      verify::ScaledThresholdPx(fundamental.threshold_px, width, height, options_.threshold_side);
  pnp_options.reprojection_px = verify::ScaledThresholdPx(pnp_options.reprojection_px, width,
                                                          height, options_.threshold_side);

  // 1. Encode.
  auto t0 = Clock::now();
  const ImageFeatures q = backend_.Extract(rgb);
  auto t1 = Clock::now();
  r.times.encode_ms = Ms(t0, t1);
  r.times.preprocess_ms = std::min(q.preprocess_ms, r.times.encode_ms);

  // 2. Retrieve.
  const int depth =
      std::min<int64_t>(std::max(options_.top_k, options_.retrieval_depth), index_.size());
  const retrieval::TopK top =
      ann_ ? ann_->Search(q.global.reshape({1, -1}), depth)
           : retrieval::TopKInnerProduct(q.global.reshape({1, -1}), index_.global(), depth);
  auto t2 = Clock::now();
  r.times.retrieval_ms = Ms(t1, t2);
  int64_t listed = top.indices.size(1);
  const at::Tensor found = top.indices[0];
  while (listed > 0 && found[listed - 1].item<int64_t>() < 0)
    --listed;                                                   // the graph reached fewer views
  const int64_t k = std::min<int64_t>(listed, options_.top_k);  // matched and re-ranked
  for (int64_t i = 0; i < listed; ++i) {
    Candidate c;
    c.view = top.indices[0][i].item<int64_t>();
    c.id = db_.views()[c.view].id;
    c.retrieval_rank = static_cast<int>(i);
    c.score = top.scores[0][i].item<float>();
    r.retrieved.push_back(c);
  }

  // 3-4. Match and verify each candidate.
  std::vector<MatchPairs> matches(k);
  std::vector<std::vector<Eigen::Vector2d>> query_points(k);  // per match (refined or keypoints)
  std::vector<std::vector<uint8_t>> masks(k);
  for (int64_t i = 0; i < k; ++i) {
    auto a = Clock::now();
    const retrieval::ViewFeatures ref = index_.View(r.retrieved[i].view);
    matches[i] = backend_.Match(q, ref);
    query_points[i] = MatchedQueryPoints(q, ref.descriptors, matches[i]);
    auto b = Clock::now();
    r.times.matching_ms += Ms(a, b);
    r.retrieved[i].verified = true;
    r.retrieved[i].matches = static_cast<int>(matches[i].size());
    std::vector<Eigen::Vector2d> pb;
    const at::Tensor rk_t = ref.keypoints.contiguous();
    const auto rk = rk_t.accessor<float, 2>();
    for (const auto& [qi, ri] : matches[i]) pb.emplace_back(rk[ri][0], rk[ri][1]);
    const verify::FundamentalResult f = verify::VerifyFundamental(query_points[i], pb, fundamental);
    r.retrieved[i].inliers = f.inliers;
    masks[i] = f.inlier_mask;
    r.times.verification_ms += Ms(b, Clock::now());
  }
  std::vector<int> order(k);
  std::iota(order.begin(), order.end(), 0);
  std::stable_sort(order.begin(), order.end(),
                   [&](int a, int b) { return r.retrieved[a].inliers > r.retrieved[b].inliers; });
  for (int i : order) r.reranked.push_back(r.retrieved[i]);
  for (int64_t i = k; i < listed; ++i)
    r.reranked.push_back(r.retrieved[i]);  // beyond Top-K: retrieval order
  if (k == 0) {
    r.reason = "no candidates retrieved";
    return r;
  }

  // 5. Lift the Top-1 inliers to 3D and solve the pose.
  auto t5 = Clock::now();
  const int best = order[0];
  const Candidate& top1 = r.retrieved[best];
  r.verified_inliers = top1.inliers;
  if (options_.min_verified_inliers > 0 && top1.inliers < options_.min_verified_inliers) {
    r.reason = "gated: the Top-1 has " + std::to_string(top1.inliers) + " fundamental inliers (< " +
               std::to_string(options_.min_verified_inliers) + ", --min-inliers)";
    r.times.pnp_ms = Ms(t5, Clock::now());
    return r;
  }
  // Always solve: without a fundamental matrix (fewer than 8 matches, degenerate), all matches.
  const bool use_all = top1.inliers == 0;
  const CoordinateMap* cmap = nullptr;
  try {
    cmap = &Coordinates(top1.view);
  } catch (const Error& e) {
    r.reason = "missing coordinate map for view " + top1.id + ": " + e.what();
    r.times.pnp_ms = Ms(t5, Clock::now());
    return r;
  }
  const ViewRow& row = db_.views()[top1.view];
  const double sx = double(cmap->width()) / row.camera.width,
               sy = double(cmap->height()) / row.camera.height;
  const retrieval::ViewFeatures ref = index_.View(top1.view);
  const at::Tensor rk_t = ref.keypoints.contiguous();
  const auto rk = rk_t.accessor<float, 2>();
  std::vector<Eigen::Vector2d> uv;
  std::vector<Eigen::Vector3d> xyz;
  for (size_t m = 0; m < matches[best].size(); ++m) {
    if (!use_all && !masks[best][m]) continue;
    const int ri = matches[best][m].second;
    const auto p = cmap->Sample(rk[ri][0] * sx, rk[ri][1] * sy);
    if (!p) continue;
    uv.push_back(query_points[best][m]);
    xyz.push_back(*p);
  }
  // PnP-level perturbations (retrieval and matching stay fixed).
  std::mt19937_64 rng(seed ^ 0x9e3779b97f4a7c15ull);
  if (options_.coord_noise_px > 0) {
    std::normal_distribution<double> n(0, options_.coord_noise_px);
    for (auto& x : uv) x += Eigen::Vector2d(n(rng), n(rng));
  }
  if (options_.wrong_pair_fraction > 0 && uv.size() > 1) {
    std::vector<size_t> pick(uv.size());
    std::iota(pick.begin(), pick.end(), 0);
    std::shuffle(pick.begin(), pick.end(), rng);
    pick.resize(std::llround(options_.wrong_pair_fraction * uv.size()));
    if (pick.size() >= 2) {  // a cyclic shift: every picked query point gets another one's 3D point
      const Eigen::Vector2d first = uv[pick[0]];
      for (size_t i = 0; i + 1 < pick.size(); ++i) uv[pick[i]] = uv[pick[i + 1]];
      uv[pick.back()] = first;
    }
  }
  r.correspondences = static_cast<int>(uv.size());
  const verify::PnpResult pnp =
      verify::SolvePnp(uv, xyz, camera, db_.area().origin_ecef(), pnp_options);
  r.times.pnp_ms = Ms(t5, Clock::now());
  r.pnp_ran = true;
  r.pnp_inliers = pnp.inliers;
  if (!pnp.ok) {
    r.reason = "pnp: " + pnp.reason;
    return r;
  }
  r.ok = true;
  r.reprojection_rmse_px = pnp.rmse_px;
  r.reprojection_median_px = pnp.median_error_px;
  if (!pnp.inlier_indices.empty() && width > 0 && height > 0) {
    Eigen::Vector2d lo = uv[pnp.inlier_indices.front()], hi = lo;
    for (int i : pnp.inlier_indices) {
      lo = lo.cwiseMin(uv[i]);
      hi = hi.cwiseMax(uv[i]);
    }
    const Eigen::Vector2d size =
        (hi - lo).cwiseMax(0.0).cwiseMin(Eigen::Vector2d(double(width), double(height)));
    r.inlier_bbox_fraction = size.x() * size.y() / (double(width) * height);
  }
  r.ecef_from_cam = pnp.cam_from_world.Inverse();
  GeodeticAttitudeFromPose(r.ecef_from_cam, &r.position, &r.attitude);
  return r;
}

namespace {

nlohmann::json PoseJson(const Rigid3d& p) {
  return {{"position_ecef", {p.translation.x(), p.translation.y(), p.translation.z()}},
          {"quaternion_wxyz", {p.rotation.w(), p.rotation.x(), p.rotation.y(), p.rotation.z()}}};
}

Rigid3d PoseFromJson(const nlohmann::json& j) {
  const auto t = j.at("position_ecef").get<std::vector<double>>();
  const auto q = j.at("quaternion_wxyz").get<std::vector<double>>();
  RIM_CHECK(t.size() == 3 && q.size() == 4) << "pose JSON needs 3 + 4 numbers";
  return Rigid3d(Eigen::Quaterniond(q[0], q[1], q[2], q[3]), Eigen::Vector3d(t[0], t[1], t[2]));
}

nlohmann::json CandidatesJson(const std::vector<Candidate>& cs) {
  nlohmann::json a = nlohmann::json::array();
  for (const auto& c : cs)
    a.push_back({{"view", c.view},
                 {"id", c.id},
                 {"retrieval_rank", c.retrieval_rank},
                 {"score", c.score},
                 {"verified", c.verified},
                 {"matches", c.matches},
                 {"inliers", c.inliers}});
  return a;
}

std::vector<Candidate> CandidatesFromJson(const nlohmann::json& a) {
  std::vector<Candidate> cs;
  for (const auto& j : a) {
    Candidate c;
    c.view = j.at("view").get<int64_t>();
    c.id = j.at("id").get<std::string>();
    c.retrieval_rank = j.at("retrieval_rank").get<int>();
    c.score = j.at("score").get<float>();
    c.verified = j.value("verified", true);
    c.matches = j.at("matches").get<int>();
    c.inliers = j.at("inliers").get<int>();
    cs.push_back(c);
  }
  return cs;
}

}  // namespace

std::string ToJsonLine(const QueryResult& r) {
  nlohmann::json j = {{"id", r.id}, {"image", r.image}, {"ok", r.ok}};
  if (!r.ok) j["reason"] = r.reason;
  if (r.ok) {
    j["pose"] = PoseJson(r.ecef_from_cam);
    j["pose"]["lat_deg"] = r.position.lat_deg;
    j["pose"]["lon_deg"] = r.position.lon_deg;
    j["pose"]["h_m"] = r.position.h_m;
    j["pose"]["yaw_deg"] = r.attitude.yaw_deg;
    j["pose"]["pitch_deg"] = r.attitude.pitch_deg;
    j["pose"]["roll_deg"] = r.attitude.roll_deg;
  }
  j["verified_inliers"] = r.verified_inliers;
  j["pnp"] = {{"ran", r.pnp_ran},
              {"correspondences", r.correspondences},
              {"inliers", r.pnp_inliers},
              {"inlier_ratio", r.pnp_inlier_ratio()},
              {"reprojection_rmse_px", r.reprojection_rmse_px},
              {"reprojection_median_px", r.reprojection_median_px}};
  j["retrieved"] = CandidatesJson(r.retrieved);
  j["reranked"] = CandidatesJson(r.reranked);
  j["times_ms"] = {{"encode", r.times.encode_ms},
                   {"retrieval", r.times.retrieval_ms},
                   {"matching", r.times.matching_ms},
                   {"verification", r.times.verification_ms},
                   {"pnp", r.times.pnp_ms},
                   {"preprocess", r.times.preprocess_ms},
                   {"paper_protocol", r.times.paper_ms()}};
  if (r.ground_truth) j["ground_truth"] = PoseJson(*r.ground_truth);
  if (r.confidence) {
    j["confidence"] = *r.confidence;
    if (r.accepted) j["accepted"] = *r.accepted;
    j["pnp"]["inlier_bbox_fraction"] = r.inlier_bbox_fraction;
  }
  return j.dump();
}

QueryResult FromJsonLine(const std::string& line) {
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(line);
  } catch (const nlohmann::json::exception& e) {
    RIM_FAIL() << "malformed localization line: " << e.what();
  }
  QueryResult r;
  r.id = j.at("id").get<std::string>();
  r.image = j.value("image", std::string());
  r.ok = j.at("ok").get<bool>();
  r.reason = j.value("reason", std::string());
  if (r.ok) {
    r.ecef_from_cam = PoseFromJson(j.at("pose"));
    GeodeticAttitudeFromPose(r.ecef_from_cam, &r.position, &r.attitude);
  }
  const auto& p = j.at("pnp");
  r.pnp_ran = p.value("ran", r.ok);
  r.correspondences = p.at("correspondences").get<int>();
  r.pnp_inliers = p.at("inliers").get<int>();
  r.reprojection_rmse_px = p.at("reprojection_rmse_px").get<double>();
  r.reprojection_median_px = p.at("reprojection_median_px").get<double>();
  r.retrieved = CandidatesFromJson(j.at("retrieved"));
  r.reranked = CandidatesFromJson(j.at("reranked"));
  r.verified_inliers =
      j.value("verified_inliers", r.reranked.empty() ? 0 : r.reranked.front().inliers);
  const auto& t = j.at("times_ms");
  r.times = {t.at("encode").get<double>(),   t.at("retrieval").get<double>(),
             t.at("matching").get<double>(), t.at("verification").get<double>(),
             t.at("pnp").get<double>(),      t.value("preprocess", 0.0)};
  if (j.contains("ground_truth")) r.ground_truth = PoseFromJson(j.at("ground_truth"));
  r.inlier_bbox_fraction = p.value("inlier_bbox_fraction", 0.0);
  if (j.contains("confidence")) r.confidence = j.at("confidence").get<double>();
  if (j.contains("accepted")) r.accepted = j.at("accepted").get<bool>();
  return r;
}

}  // namespace rim::localize
