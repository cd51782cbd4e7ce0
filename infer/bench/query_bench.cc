#include "infer/bench/query_bench.h"

#include <torch/torch.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <chrono>
#include <fmt/format.h>
#include <map>
#include <memory>
#include <random>

#include "data/core/check.h"
#include "infer/bench/bench.h"
#include "infer/core/device.h"
#include "infer/localize/features.h"
#include "infer/retrieval/topk.h"
#include "infer/verify/verify.h"

namespace rim::bench {
namespace {

using Clock = std::chrono::steady_clock;
double Ms(Clock::time_point a, Clock::time_point b) {
  return std::chrono::duration<double, std::milli>(b - a).count();
}

double MedianOf(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  const size_t n = v.size();
  return n == 0 ? 0 : n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

// A nadir camera over the plane z = 0 of the area frame: cam_from_area = (R, t).
struct PlaneCamera {
  Eigen::Matrix3d R;
  Eigen::Vector3d t;
  Eigen::Vector3d Centre() const { return -R.transpose() * t; }
  // The plane point seen at pixel uv.
  Eigen::Vector3d Lift(const PinholeCamera& cam, const Eigen::Vector2d& uv) const {
    const Eigen::Vector3d d = R.transpose() * cam.Unproject(uv), c = Centre();
    return c + (-c.z() / d.z()) * d;
  }
};

PlaneCamera Camera(const Eigen::Vector3d& centre, double yaw_deg) {
  Eigen::Matrix3d down;
  down << 1, 0, 0, 0, -1, 0, 0, 0, -1;  // x right, y towards -Y, z down
  const Eigen::Matrix3d r = down * Eigen::AngleAxisd(yaw_deg * M_PI / 180, Eigen::Vector3d::UnitZ())
                                       .toRotationMatrix()
                                       .transpose();
  return {r, -r * centre};
}

// Candidate i's cached features (see the header) and the camera it was "rendered" from.
struct Candidate {
  retrieval::ViewFeatures features;
  PlaneCamera camera;
};

Candidate MakeCandidate(const localize::ImageFeatures& q, const PinholeCamera& cam,
                        const PlaneCamera& qcam, int i, std::mt19937_64& rng) {
  const int64_t n = q.keypoints.size(0), c = q.descriptors.size(1);
  Candidate out;
  out.camera = Camera({25.0 + 10 * i, -15.0 + 5 * i, 510.0}, 5.0 * (i + 1));
  const double fraction = 0.5 / (i + 1);
  std::uniform_real_distribution<double> u01(0, 1), uw(0, cam.width), uh(0, cam.height);
  std::normal_distribution<double> px(0, 0.5);
  at::Tensor kp = torch::empty({n, 2});
  at::Tensor desc = torch::nn::functional::normalize(
      torch::randn({n, c}), torch::nn::functional::NormalizeFuncOptions().dim(-1));
  const at::Tensor qd = q.descriptors.to(torch::kFloat).contiguous();
  auto k = kp.accessor<float, 2>();
  auto qk = q.keypoints.accessor<float, 2>();
  for (int64_t j = 0; j < n; ++j) {
    bool seen = u01(rng) < fraction;
    Eigen::Vector2d uv;
    if (seen) {
      const Eigen::Vector3d p = out.camera.R * qcam.Lift(cam, {qk[j][0], qk[j][1]}) + out.camera.t;
      uv = cam.Project(p) + Eigen::Vector2d(px(rng), px(rng));
      seen = uv.x() >= 0 && uv.y() >= 0 && uv.x() < cam.width && uv.y() < cam.height;
    }
    if (!seen) uv = {uw(rng), uh(rng)};
    k[j][0] = float(uv.x());
    k[j][1] = float(uv.y());
    if (seen)
      desc[j] =
          torch::nn::functional::normalize(qd[j] + 0.3 / std::sqrt(double(c)) * torch::randn({c}),
                                           torch::nn::functional::NormalizeFuncOptions().dim(0));
  }
  // Shuffle the reference keypoints so matches are not on the diagonal.
  const at::Tensor perm = torch::randperm(n);
  out.features.keypoints = kp.index_select(0, perm).contiguous();
  out.features.descriptors = desc.index_select(0, perm).contiguous();
  out.features.scores = torch::ones({n});
  return out;
}

}  // namespace

void QueryBenchOptions::Check() const {
  RIM_CHECK(size > 0 && size % 14 == 0)
      << "query bench size must be a positive multiple of 14, got " << size;
  RIM_CHECK(num_keypoints >= 8 && num_keypoints <= int64_t(size) * size)
      << "query bench keypoints must lie in 8.." << int64_t(size) * size;
  RIM_CHECK(preset == "paper" || preset == "tiny")
      << "query bench preset must be paper or tiny, got " << preset;
  RIM_CHECK(!ks.empty()) << "query bench needs at least one K";
  for (int k : ks)
    RIM_CHECK(k > 0 && k <= views) << "K must lie in 1..views (" << views << "), got " << k;
  RIM_CHECK(warmup >= 0 && queries > 0) << "query bench needs queries > 0 and warmup >= 0";
}

QueryBenchReport RunQueryBench(const QueryBenchOptions& o) {
  o.Check();
  QueryBenchReport report;
  report.runtime = RuntimeSummary() + ", precision " + PrecisionName(o.precision);
  const int kmax = *std::max_element(o.ks.begin(), o.ks.end());
  const PinholeCamera cam = PinholeCamera::FromFocal(o.size, o.size, 300.0);
  const PlaneCamera qcam = Camera({0, 0, 500}, 0);
  const Eigen::Vector3d origin_ecef(4.0e6, 1.0e6, 4.8e6);
  std::vector<std::string> paths{"rim"};
  if (o.separate) paths.push_back("separate");
  at::Tensor database;  // made once the global width is known
  for (const std::string& path : paths) {
    localize::BackendOptions bo;
    bo.kind = localize::ParseLocalMethod(path);
    bo.rim_preset = o.preset;
    bo.retriever_model = o.preset;
    bo.separate_preset = o.preset;
    bo.height = bo.width = o.size;
    bo.num_keypoints = int(o.num_keypoints);
    bo.device = o.device;
    bo.precision = o.precision;
    std::unique_ptr<localize::FeatureBackend> backend = localize::MakeBackend(bo);
    torch::manual_seed(1);
    std::mt19937_64 rng(7);
    // A smooth random picture (noise blurred by a down/up-sampling) per query.
    auto picture = [&](int q) {
      torch::manual_seed(100 + q);
      at::Tensor low = torch::rand({1, 3, o.size / 14, o.size / 14});
      return torch::nn::functional::interpolate(low, torch::nn::functional::InterpolateFuncOptions()
                                                         .size(std::vector<int64_t>{o.size, o.size})
                                                         .mode(torch::kBilinear)
                                                         .align_corners(false))[0]
          .clamp(0, 1)
          .contiguous();
    };
    for (int w = 0; w < o.warmup; ++w) backend->Extract(picture(-1 - w));
    // Per K: per-query stage times.
    std::map<int, std::vector<std::array<double, 8>>> times;
    std::map<int, std::vector<double>> top1_matches, top1_inliers;
    std::map<int, bool> pose_ok;
    for (int q = 0; q < o.queries; ++q) {
      const at::Tensor rgb = picture(q);
      const auto t0 = Clock::now();
      localize::ImageFeatures f = backend->Extract(rgb);
      const double encode = Ms(t0, Clock::now());
      const double preprocess = std::min(f.preprocess_ms, encode);
      // Random weights give nearly parallel descriptors that no matcher can pair: the timed
      // matching works on random unit descriptors of the same shape (same cost, real matches).
      f.descriptors =
          torch::nn::functional::normalize(torch::randn(f.descriptors.sizes()),
                                           torch::nn::functional::NormalizeFuncOptions().dim(-1))
              .to(f.descriptors.scalar_type());
      if (!database.defined()) {
        torch::manual_seed(3);
        database =
            torch::nn::functional::normalize(torch::randn({o.views, f.global.numel()}),
                                             torch::nn::functional::NormalizeFuncOptions().dim(-1));
      }
      const auto t1 = Clock::now();
      const retrieval::TopK top =
          retrieval::TopKInnerProduct(f.global.reshape({1, -1}), database, kmax);
      const double retrieval = Ms(t1, Clock::now());
      RIM_CHECK(top.indices.size(1) == kmax)
          << "retrieval returned " << top.indices.size(1) << " candidates";
      std::vector<Candidate> cands;
      for (int i = 0; i < kmax; ++i) cands.push_back(MakeCandidate(f, cam, qcam, i, rng));
      const auto qk = f.keypoints.accessor<float, 2>();
      // Matching and verification per candidate, once; a K's stage time sums its first K.
      std::vector<double> match_ms(kmax), verify_ms(kmax);
      std::vector<localize::MatchPairs> matches(kmax);
      std::vector<verify::FundamentalResult> fund(kmax);
      for (int i = 0; i < kmax; ++i) {
        const auto a = Clock::now();
        matches[i] = backend->Match(f, cands[i].features);
        const auto b = Clock::now();
        std::vector<Eigen::Vector2d> pa, pb;
        const auto rk = cands[i].features.keypoints.accessor<float, 2>();
        for (const auto& [qi, ri] : matches[i]) {
          pa.emplace_back(qk[qi][0], qk[qi][1]);
          pb.emplace_back(rk[ri][0], rk[ri][1]);
        }
        fund[i] = verify::VerifyFundamental(pa, pb);
        match_ms[i] = Ms(a, b);
        verify_ms[i] = Ms(b, Clock::now());
      }
      for (int k : o.ks) {
        double m = 0, v = 0;
        int best = 0;
        for (int i = 0; i < k; ++i) {
          m += match_ms[i];
          v += verify_ms[i];
          if (fund[i].inliers > fund[best].inliers) best = i;
        }
        // PnP on the re-ranked top-1: its inliers lifted through the candidate's "coordinate map".
        const auto p0 = Clock::now();
        const auto rk = cands[best].features.keypoints.accessor<float, 2>();
        std::vector<Eigen::Vector2d> uv;
        std::vector<Eigen::Vector3d> xyz;
        for (size_t j = 0; j < matches[best].size(); ++j) {
          if (!fund[best].ok || !fund[best].inlier_mask[j]) continue;
          const auto [qi, ri] = matches[best][j];
          uv.emplace_back(qk[qi][0], qk[qi][1]);
          xyz.push_back(cands[best].camera.Lift(cam, {rk[ri][0], rk[ri][1]}));
        }
        const verify::PnpResult pnp = verify::SolvePnp(uv, xyz, cam, origin_ecef);
        const double pnp_ms = Ms(p0, Clock::now());
        times[k].push_back({encode, retrieval, m, v, pnp_ms, encode + retrieval + m + v + pnp_ms,
                            preprocess, encode - preprocess + retrieval + m + v});
        top1_matches[k].push_back(double(matches[best].size()));
        top1_inliers[k].push_back(double(fund[best].inliers));
        pose_ok[k] = (q == 0 || pose_ok[k]) && pnp.ok;
      }
    }
    for (int k : o.ks) {
      QueryStageTimes row;
      row.path = path;
      row.k = k;
      auto col = [&](int c) {
        std::vector<double> v;
        for (const auto& t : times[k]) v.push_back(t[size_t(c)]);
        return MedianOf(v);
      };
      row.encode_ms = col(0);
      row.retrieval_ms = col(1);
      row.matching_ms = col(2);
      row.verification_ms = col(3);
      row.pnp_ms = col(4);
      row.total_ms = col(5);
      row.preprocess_ms = col(6);
      double paper = 0;
      for (const auto& t : times[k]) paper += t[7];
      row.paper_ms = times[k].empty() ? 0 : paper / double(times[k].size());
      row.queries = o.queries;
      row.warmup = o.warmup;
      row.matches = MedianOf(top1_matches[k]);
      row.inliers = MedianOf(top1_inliers[k]);
      row.pose_ok = pose_ok[k];
      report.rows.push_back(row);
    }
  }
  return report;
}

std::string FormatQueryBenchReport(const QueryBenchReport& r) {
  std::string s = "runtime: " + r.runtime + "\n";
  const int queries = r.rows.empty() ? 0 : r.rows.front().queries,
            warmup = r.rows.empty() ? 0 : r.rows.front().warmup;
  s += fmt::format(
      "per query, one at a time after {} warm-up queries, {} timed (synthetic database, random "
      "weights)\n",
      warmup, queries);
  s += "  stages, total: medians, end to end (encode includes the input preparation, total the "
       "PnP)\n";
  s += fmt::format(
      "  paper: the paper's latency protocol, the mean of encode without the input preparation + "
      "retrieval + matching + verify, no PnP (the paper averages 100 queries after 3 warm-ups{})\n",
      queries == 100 && warmup == 3 ? "; as here" : "");
  s += fmt::format("{:<9} {:>3} {:>9} {:>9} {:>9} {:>9} {:>7} {:>9} {:>9}  {:>7} {:>7} {}\n",
                   "path", "K", "encode", "retrieval", "matching", "verify", "PnP", "total",
                   "paper", "matches", "inliers", "pose");
  std::map<int, std::pair<double, double>> by_k, paper_by_k;
  for (const auto& x : r.rows) {
    s += fmt::format(
        "{:<9} {:>3} {:>9.1f} {:>9.1f} {:>9.1f} {:>9.1f} {:>7.1f} {:>9.1f} {:>9.1f}  {:>7.0f} "
        "{:>7.0f} {}\n",
        x.path, x.k, x.encode_ms, x.retrieval_ms, x.matching_ms, x.verification_ms, x.pnp_ms,
        x.total_ms, x.paper_ms, x.matches, x.inliers, x.pose_ok ? "ok" : "FAILED");
    (x.path == "rim" ? by_k[x.k].first : by_k[x.k].second) = x.total_ms;
    (x.path == "rim" ? paper_by_k[x.k].first : paper_by_k[x.k].second) = x.paper_ms;
  }
  for (const auto& [k, p] : by_k) {
    const auto& pp = paper_by_k[k];
    if (p.second > 0)
      s += fmt::format("K={}: separate / rim = {:.2f}x end to end, {:.2f}x paper protocol\n", k,
                       p.second / p.first, pp.second / pp.first);
  }
  // No ratio against a figure measured on another day: compare paths run side by side only.
  return s;
}

}  // namespace rim::bench
