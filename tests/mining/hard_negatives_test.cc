#include "mining/hard_negatives.h"

#include <gtest/gtest.h>
#include <torch/torch.h>

#include <algorithm>
#include <set>

#include "data/core/check.h"
#include "tests/test_util.h"

namespace rim::mining {
namespace {

// Brute force Algorithm A.1 with the documented positive rule, for comparison.
std::vector<Triplet> Reference(const at::Tensor& va, const std::vector<Eigen::Vector3d>& ta,
                               const at::Tensor& vg, const std::vector<Eigen::Vector3d>& tg,
                               const MiningOptions& o) {
  at::Tensor a = va / va.norm(2, 1, true), g = vg / vg.norm(2, 1, true);
  at::Tensor sim = a.matmul(g.t());
  std::vector<Triplet> out;
  for (int64_t i = 0; i < a.size(0); ++i) {
    std::vector<std::pair<float, int64_t>> order;
    for (int64_t j = 0; j < g.size(0); ++j) {
      if (o.anchors_in_gallery && j == i) continue;
      order.emplace_back(sim[i][j].item<float>(), j);
    }
    std::stable_sort(order.begin(), order.end(),
                     [](auto& x, auto& y) { return x.first > y.first; });
    order.resize(std::min<size_t>(order.size(), size_t(o.top_m)));
    int64_t best_p = -1;
    float best_s = -2;
    for (int64_t j = 0; j < g.size(0); ++j) {
      if (o.anchors_in_gallery && j == i) continue;
      if ((tg[j] - ta[i]).norm() < o.tau_d / 3 && sim[i][j].item<float>() > best_s) {
        best_s = sim[i][j].item<float>();
        best_p = j;
      }
    }
    for (auto [s, n] : order) {
      if ((tg[n] - ta[i]).norm() > o.tau_d && s > o.tau_s && best_p >= 0) {
        Triplet t;
        t.anchor = i, t.positive = best_p, t.negative = n;
        out.push_back(t);
      }
    }
  }
  return out;
}

struct Scene {
  at::Tensor va, vg;
  std::vector<Eigen::Vector3d> ta, tg;
};

// Gallery on a 10 m grid line; descriptors that drift slowly along the line and repeat with a
// period of 300 m, so far-away look-alikes exist.
Scene MakeScene(int64_t n_gallery, int64_t dim) {
  Scene s;
  at::Tensor basis = torch::randn({30, dim});
  s.vg = torch::empty({n_gallery, dim});
  for (int64_t i = 0; i < n_gallery; ++i) {
    s.tg.emplace_back(10.0 * i, 0.0, 100.0);
    s.vg[i] = basis[i % 30] + 0.3 * torch::randn({dim});
  }
  for (int64_t i = 0; i < n_gallery; i += 3) {
    s.ta.emplace_back(10.0 * i + 2.0, 1.0, 100.0);
  }
  s.va = torch::empty({int64_t(s.ta.size()), dim});
  for (int64_t k = 0; k < s.va.size(0); ++k)
    s.va[k] = basis[(3 * k) % 30] + 0.3 * torch::randn({dim});
  return s;
}

TEST(Mining, EveryTripletSatisfiesTheRulesAndMatchesBruteForce) {
  Scene s = MakeScene(120, 32);
  MiningOptions o;
  o.top_m = 8;
  o.tau_d = 50;
  o.tau_s = 0.3;
  o.anchor_chunk = 7;  // small chunks: exercises the running Top-M merge
  o.gallery_chunk = 13;
  MiningReport r = MineHardNegatives(s.va, s.ta, s.vg, s.tg, o);
  ASSERT_FALSE(r.triplets.empty());
  for (const Triplet& t : r.triplets) {
    EXPECT_GT(t.dist_negative, o.tau_d);
    EXPECT_LT(t.dist_positive, o.tau_d / 3);
    EXPECT_GT(t.cos_negative, o.tau_s);
    EXPECT_NEAR(t.dist_negative, (s.tg[t.negative] - s.ta[t.anchor]).norm(), 1e-9);
  }
  std::vector<Triplet> ref = Reference(s.va, s.ta, s.vg, s.tg, o);
  ASSERT_EQ(r.triplets.size(), ref.size());
  for (size_t i = 0; i < ref.size(); ++i) {
    EXPECT_EQ(r.triplets[i].anchor, ref[i].anchor);
    EXPECT_EQ(r.triplets[i].positive, ref[i].positive);
    EXPECT_EQ(r.triplets[i].negative, ref[i].negative);
  }
  std::set<int64_t> anchors;
  for (const Triplet& t : r.triplets) anchors.insert(t.anchor);
  EXPECT_EQ(int64_t(anchors.size()), r.anchors_with_negatives - r.anchors_without_positive);

  // One big chunk gives the same result.
  o.anchor_chunk = 4096;
  o.gallery_chunk = 4096;
  MiningReport r2 = MineHardNegatives(s.va, s.ta, s.vg, s.tg, o);
  ASSERT_EQ(r2.triplets.size(), r.triplets.size());
}

TEST(Mining, AnchorsInGalleryExcludeThemselves) {
  Scene s = MakeScene(60, 16);
  MiningOptions o;
  o.top_m = 5;
  o.tau_s = -1;
  o.anchors_in_gallery = true;
  o.gallery_chunk = 11;
  MiningReport r = MineHardNegatives(s.vg, s.tg, s.vg, s.tg, o);
  for (const Triplet& t : r.triplets) {
    EXPECT_NE(t.anchor, t.negative);
    EXPECT_NE(t.anchor, t.positive);
  }
  std::vector<Triplet> ref = Reference(s.vg, s.tg, s.vg, s.tg, o);
  EXPECT_EQ(r.triplets.size(), ref.size());
}

TEST(Mining, TripletFileRoundTripAndErrors) {
  Scene s = MakeScene(60, 16);
  MiningOptions o;
  o.tau_s = 0.2;
  MiningReport r = MineHardNegatives(s.va, s.ta, s.vg, s.tg, o);
  ASSERT_FALSE(r.triplets.empty());
  std::string dir = test::MakeTempDir("mining");
  WriteTripletsCsv(dir + "/t.csv", r, {}, {});
  std::vector<Triplet> back = ReadTripletsCsv(dir + "/t.csv");
  ASSERT_EQ(back.size(), r.triplets.size());
  for (size_t i = 0; i < back.size(); ++i) {
    EXPECT_EQ(back[i].negative, r.triplets[i].negative);
    EXPECT_NEAR(back[i].dist_negative, r.triplets[i].dist_negative, 1e-6);
  }
  std::vector<Eigen::Vector3d> bad = s.ta;
  bad[0].x() = NAN;
  EXPECT_THROW(MineHardNegatives(s.va, bad, s.vg, s.tg, o), rim::Error);
  o.top_m = 0;
  EXPECT_THROW(MineHardNegatives(s.va, s.ta, s.vg, s.tg, o), rim::Error);
}

}  // namespace
}  // namespace rim::mining
