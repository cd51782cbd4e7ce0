#include "mining/hard_negatives.h"

#include <torch/torch.h>

#include <chrono>
#include <cmath>
#include <fstream>
#include <sstream>
#include <unordered_map>

#include "data/core/check.h"
#include "data/core/strings.h"
#include "data/core/fs.h"

namespace rim::mining {
namespace {

// Spatial hash of points in cubic cells of side `cell`.
class PointGrid {
 public:
  PointGrid(const std::vector<Eigen::Vector3d>& points, double cell)
      : points_(points), cell_(cell) {
    for (size_t i = 0; i < points.size(); ++i) cells_[Key(Cell(points[i]))].push_back(int64_t(i));
  }
  // Indices within `radius` (< cell) of p.
  std::vector<int64_t> Within(const Eigen::Vector3d& p, double radius) const {
    std::vector<int64_t> out;
    Eigen::Vector3i c = Cell(p);
    for (int dx = -1; dx <= 1; ++dx)
      for (int dy = -1; dy <= 1; ++dy)
        for (int dz = -1; dz <= 1; ++dz) {
          auto it = cells_.find(Key(c + Eigen::Vector3i(dx, dy, dz)));
          if (it == cells_.end()) continue;
          for (int64_t i : it->second) {
            if ((points_[size_t(i)] - p).norm() < radius) out.push_back(i);
          }
        }
    std::sort(out.begin(), out.end());
    return out;
  }

 private:
  Eigen::Vector3i Cell(const Eigen::Vector3d& p) const {
    return Eigen::Vector3i(int(std::floor(p.x() / cell_)), int(std::floor(p.y() / cell_)),
                           int(std::floor(p.z() / cell_)));
  }
  static int64_t Key(const Eigen::Vector3i& c) {
    return (int64_t(c.x()) * 73856093) ^ (int64_t(c.y()) * 19349663) ^ (int64_t(c.z()) * 83492791);
  }
  const std::vector<Eigen::Vector3d>& points_;
  double cell_;
  std::unordered_map<int64_t, std::vector<int64_t>> cells_;
};

at::Tensor Normalize(const at::Tensor& x) { return x / x.norm(2, 1, true).clamp_min(1e-12); }

}  // namespace

void MiningOptions::Check() const {
  RIM_CHECK_GT(top_m, 0) << "mining top_m must be positive";
  RIM_CHECK(tau_d > 0 && std::isfinite(tau_d)) << "mining tau_d must be positive, got " << tau_d;
  RIM_CHECK(tau_s >= -1 && tau_s <= 1) << "mining tau_s is a cosine in [-1, 1], got " << tau_s;
  RIM_CHECK(anchor_chunk > 0 && gallery_chunk > 0) << "mining chunk sizes must be positive";
}

MiningReport MineHardNegatives(const at::Tensor& anchor_descriptors,
                               const std::vector<Eigen::Vector3d>& anchor_positions,
                               const at::Tensor& gallery_descriptors,
                               const std::vector<Eigen::Vector3d>& gallery_positions,
                               const MiningOptions& options,
                               const std::function<void(int64_t, int64_t)>& progress) {
  options.Check();
  RIM_CHECK(anchor_descriptors.dim() == 2 && gallery_descriptors.dim() == 2 &&
            anchor_descriptors.size(1) == gallery_descriptors.size(1))
      << "mining needs (A, D) anchor and (G, D) gallery descriptors, got "
      << anchor_descriptors.sizes() << " and " << gallery_descriptors.sizes();
  const int64_t num_a = anchor_descriptors.size(0), num_g = gallery_descriptors.size(0);
  RIM_CHECK(int64_t(anchor_positions.size()) == num_a)
      << "mining: " << anchor_positions.size() << " anchor positions for " << num_a
      << " descriptors";
  RIM_CHECK(int64_t(gallery_positions.size()) == num_g)
      << "mining: " << gallery_positions.size() << " gallery positions for " << num_g
      << " descriptors";
  RIM_CHECK(!options.anchors_in_gallery || num_a == num_g)
      << "anchors_in_gallery needs as many anchors as gallery views";
  for (const auto* positions : {&anchor_positions, &gallery_positions}) {
    for (size_t i = 0; i < positions->size(); ++i) {
      RIM_CHECK((*positions)[i].allFinite()) << "mining: position " << i << " is not finite";
    }
  }
  const auto start = std::chrono::steady_clock::now();
  torch::NoGradGuard no_grad;
  MiningReport report;
  report.anchors = num_a;
  const int64_t m = std::min<int64_t>(options.top_m + (options.anchors_in_gallery ? 1 : 0), num_g);
  PointGrid grid(gallery_positions, options.tau_d / 3.0);
  at::Tensor gallery = Normalize(gallery_descriptors.to(torch::kFloat));

  for (int64_t a0 = 0; a0 < num_a; a0 += options.anchor_chunk) {
    const int64_t na = std::min(options.anchor_chunk, num_a - a0);
    at::Tensor anchors =
        Normalize(anchor_descriptors.narrow(0, a0, na).to(gallery.device()).to(torch::kFloat));
    // Running Top-M over gallery chunks.
    at::Tensor best_sim, best_idx;
    for (int64_t g0 = 0; g0 < num_g; g0 += options.gallery_chunk) {
      const int64_t ng = std::min(options.gallery_chunk, num_g - g0);
      at::Tensor sim = anchors.matmul(gallery.narrow(0, g0, ng).t());
      if (options.anchors_in_gallery) {
        // Exclude each anchor's own gallery entry.
        at::Tensor rows = torch::arange(a0, a0 + na, torch::kLong);
        at::Tensor inside = (rows >= g0).logical_and(rows < g0 + ng);
        at::Tensor r = torch::arange(na, torch::kLong).masked_select(inside);
        at::Tensor c = rows.masked_select(inside) - g0;
        if (r.numel() > 0) sim.index_put_({r.to(sim.device()), c.to(sim.device())}, -INFINITY);
      }
      const int64_t k = std::min<int64_t>(m, ng);
      auto [s, i] = sim.topk(k, 1);
      i = i + g0;
      if (!best_sim.defined()) {
        best_sim = s, best_idx = i;
      } else {
        at::Tensor cat_s = torch::cat({best_sim, s}, 1), cat_i = torch::cat({best_idx, i}, 1);
        auto [s2, order] = cat_s.topk(std::min<int64_t>(m, cat_s.size(1)), 1);
        best_sim = s2;
        best_idx = cat_i.gather(1, order);
      }
    }
    at::Tensor sim_cpu = best_sim.to(torch::kCPU).contiguous();
    at::Tensor idx_cpu = best_idx.to(torch::kCPU).contiguous();
    auto sims = sim_cpu.accessor<float, 2>();
    auto idxs = idx_cpu.accessor<int64_t, 2>();
    for (int64_t r = 0; r < na; ++r) {
      const int64_t a = a0 + r;
      const Eigen::Vector3d& ta = anchor_positions[size_t(a)];
      std::vector<std::pair<int64_t, float>> negatives;
      int kept = 0;
      for (int64_t j = 0; j < sim_cpu.size(1) && kept < options.top_m; ++j) {
        const int64_t n = idxs[r][j];
        const float s = sims[r][j];
        if (!std::isfinite(s)) continue;  // the excluded self entry
        ++kept;
        if ((gallery_positions[size_t(n)] - ta).norm() > options.tau_d && s > options.tau_s) {
          negatives.emplace_back(n, s);
        }
      }
      if (negatives.empty()) continue;
      ++report.anchors_with_negatives;
      std::vector<int64_t> near = grid.Within(ta, options.tau_d / 3.0);
      if (options.anchors_in_gallery)
        near.erase(std::remove(near.begin(), near.end(), a), near.end());
      if (near.empty()) {
        ++report.anchors_without_positive;
        continue;
      }
      at::Tensor idx = torch::tensor(near, torch::kLong).to(gallery.device());
      at::Tensor ps = gallery.index_select(0, idx).matmul(anchors[r]).to(torch::kCPU);
      const int64_t best = ps.argmax().item<int64_t>();  // first maximum = lowest index on ties
      const int64_t p = near[size_t(best)];
      for (const auto& [n, s] : negatives) {
        Triplet t;
        t.anchor = a;
        t.positive = p;
        t.negative = n;
        t.cos_negative = s;
        t.cos_positive = ps[best].item<float>();
        t.dist_negative = (gallery_positions[size_t(n)] - ta).norm();
        t.dist_positive = (gallery_positions[size_t(p)] - ta).norm();
        report.triplets.push_back(t);
      }
    }
    if (progress) progress(a0 + na, num_a);
  }
  report.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return report;
}

void WriteTripletsCsv(const std::string& path, const MiningReport& report,
                      const std::vector<std::string>& anchor_names,
                      const std::vector<std::string>& gallery_names) {
  auto name = [](const std::vector<std::string>& names, int64_t i) {
    return i >= 0 && size_t(i) < names.size() ? names[size_t(i)] : std::to_string(i);
  };
  WriteFileAtomic(path, [&](std::ostream& out) {
    out << "anchor,positive,negative,anchor_name,positive_name,negative_name,cos_positive,"
           "cos_negative,dist_positive_m,dist_negative_m\n";
    out.precision(9);
    for (const Triplet& t : report.triplets) {
      out << t.anchor << ',' << t.positive << ',' << t.negative << ','
          << name(anchor_names, t.anchor) << ',' << name(gallery_names, t.positive) << ','
          << name(gallery_names, t.negative) << ',' << t.cos_positive << ',' << t.cos_negative
          << ',' << t.dist_positive << ',' << t.dist_negative << '\n';
    }
  });
}

std::vector<Triplet> ReadTripletsCsv(const std::string& path) {
  std::ifstream in(path);
  RIM_CHECK(in.good()) << "cannot open triplet file '" << path << "'";
  std::string line;
  RIM_CHECK(std::getline(in, line) && StartsWith(line, "anchor,positive,negative"))
      << path << ": not a triplet file (missing header)";
  std::vector<Triplet> out;
  int row = 1;
  while (std::getline(in, line)) {
    ++row;
    if (line.empty()) continue;
    std::vector<std::string> f;
    std::stringstream ss(line);
    std::string cell;
    while (std::getline(ss, cell, ',')) f.push_back(cell);
    RIM_CHECK_EQ(f.size(), 10) << path << ":" << row << ": expected 10 fields, got " << f.size();
    Triplet t;
    try {
      t.anchor = std::stoll(f[0]);
      t.positive = std::stoll(f[1]);
      t.negative = std::stoll(f[2]);
      t.cos_positive = std::stof(f[6]);
      t.cos_negative = std::stof(f[7]);
      t.dist_positive = std::stod(f[8]);
      t.dist_negative = std::stod(f[9]);
    } catch (const std::exception&) {
      RIM_FAIL() << path << ":" << row << ": malformed number";
    }
    RIM_CHECK(t.anchor >= 0 && t.positive >= 0 && t.negative >= 0)
        << path << ":" << row << ": negative index";
    out.push_back(t);
  }
  return out;
}

}  // namespace rim::mining
