// The approximate (HNSW) index against the exact Top-K: recall on clustered unit descriptors,
// a save/load round trip with identical answers, and clear errors on bad files and shapes.
#include "infer/retrieval/ann.h"

#include <gtest/gtest.h>
#include <torch/torch.h>

#include <fstream>
#include <set>

#include "data/core/check.h"
#include "infer/retrieval/topk.h"
#include "tests/test_util.h"

namespace rim::retrieval {
namespace {

at::Tensor Unit(const at::Tensor& x) {
  return torch::nn::functional::normalize(x, torch::nn::functional::NormalizeFuncOptions().dim(-1));
}

TEST(Ann, HnswFindsTheExactNeighboursAndRoundTrips) {
  if (!AnnAvailable()) GTEST_SKIP() << "built without FAISS";
  torch::manual_seed(0);
  // 3000 descriptors around 60 centres (places seen from several views), 128-d.
  const at::Tensor centres = Unit(torch::randn({60, 128}));
  const at::Tensor db =
      Unit(centres.repeat({50, 1}) + 0.4 * torch::randn({3000, 128}) / std::sqrt(128.0));
  const at::Tensor queries =
      Unit(db.slice(0, 0, 200) + 0.2 * torch::randn({200, 128}) / std::sqrt(128.0));
  const int64_t k = 10;
  const TopK exact = TopKInnerProduct(queries, db, k);
  const AnnIndex ann = AnnIndex::Build(db);
  EXPECT_EQ(ann.size(), 3000);
  EXPECT_EQ(ann.dim(), 128);
  const TopK approx = ann.Search(queries, k);
  ASSERT_EQ(approx.indices.sizes(), exact.indices.sizes());
  int64_t hits = 0;
  for (int64_t q = 0; q < 200; ++q) {
    std::set<int64_t> truth;
    for (int64_t j = 0; j < k; ++j) truth.insert(exact.indices[q][j].item<int64_t>());
    for (int64_t j = 0; j < k; ++j) hits += truth.count(approx.indices[q][j].item<int64_t>());
  }
  EXPECT_GT(double(hits) / (200 * k), 0.95);  // recall@10 of the graph
  // Scores are the inner products, best first.
  const at::Tensor s = approx.scores;
  EXPECT_TRUE((s.slice(1, 0, k - 1) >= s.slice(1, 1)).all().item<bool>());
  const int64_t first = approx.indices[0][0].item<int64_t>();
  EXPECT_NEAR(approx.scores[0][0].item<float>(), (queries[0] * db[first]).sum().item<float>(),
              1e-4);

  const std::string dir = test::MakeTempDir("ann");
  ann.Save(AnnPath(dir));
  const AnnIndex back = AnnIndex::Load(AnnPath(dir), 3000, 128);
  const TopK again = back.Search(queries, k);
  EXPECT_TRUE(at::equal(again.indices, approx.indices));
  // Another database's graph, a broken file, a missing file, wrong query width: clear errors.
  EXPECT_THROW(AnnIndex::Load(AnnPath(dir), 2999, 128), rim::Error);
  EXPECT_THROW(AnnIndex::Load(dir + "/missing.faiss", 3000, 128), rim::Error);
  { std::ofstream(dir + "/broken.faiss") << "not a faiss index"; }
  EXPECT_THROW(AnnIndex::Load(dir + "/broken.faiss", 3000, 128), rim::Error);
  EXPECT_THROW(ann.Search(torch::randn({1, 64}), k), rim::Error);
  EXPECT_THROW(AnnIndex::Build(torch::full({4, 8}, NAN)), rim::Error);
  AnnOptions bad;
  bad.hnsw_m = 2;
  EXPECT_THROW(AnnIndex::Build(db, bad), rim::Error);
}

}  // namespace
}  // namespace rim::retrieval
