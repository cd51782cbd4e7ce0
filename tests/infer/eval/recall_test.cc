#include "infer/eval/recall.h"

#include <gtest/gtest.h>
#include <torch/torch.h>

namespace rim::eval {
namespace {

TEST(Recall, HandCountedHits) {
  // Database on the x axis every 20 m, at height 0; queries at x = 5 (h 30) and x = 100 (h 0).
  std::vector<Eigen::Vector3d> db;
  for (int i = 0; i < 10; ++i) db.emplace_back(20.0 * i, 0, 0);
  std::vector<Eigen::Vector3d> q = {{5, 0, 30}, {100, 0, 0}};
  // Query 0 ranks view 9 (175 m away), then view 0 (xy 5 m, 3d 30.4 m). Query 1 ranks view 5 first.
  at::Tensor ranked = torch::tensor(std::vector<int64_t>{9, 0, 1, 5, 4, 6}).reshape({2, 3});
  RecallOptions o;
  o.ks = {1, 2};
  o.radii_m = {25, 50};
  RecallTable t = RecallFromRanking(ranked, q, db, o);
  EXPECT_DOUBLE_EQ(t.at("R@1/25m/3d"), 0.5);
  EXPECT_DOUBLE_EQ(t.at("R@2/25m/3d"), 0.5);  // 30.4 m in 3D
  EXPECT_DOUBLE_EQ(t.at("R@2/25m/xy"), 1.0);  // 5 m in XY
  EXPECT_DOUBLE_EQ(t.at("R@2/50m/3d"), 1.0);
}

TEST(Recall, InnerProductRankingIsExactAcrossChunks) {
  at::Tensor db = torch::randn({50, 8});
  at::Tensor q = db.index_select(0, torch::tensor(std::vector<int64_t>{3, 17, 42})) * 2.0;
  at::Tensor r = RankByInnerProduct(q, db, 5, 2);
  EXPECT_EQ(r[0][0].item<int64_t>(), 3);
  EXPECT_EQ(r[1][0].item<int64_t>(), 17);
  EXPECT_EQ(r[2][0].item<int64_t>(), 42);
  EXPECT_TRUE(at::equal(r, RankByInnerProduct(q, db, 5, 1024)));
}

}  // namespace
}  // namespace rim::eval
