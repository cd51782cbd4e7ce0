// Exact chunked Top-K against a full sort; the memory-mapped index round-trips, resumes, and
// refuses a model it was not built by.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <filesystem>

#include "data/core/check.h"
#include "infer/retrieval/index.h"
#include "infer/retrieval/topk.h"
#include "tests/test_util.h"

namespace rim::retrieval {
namespace {

at::Tensor Normalized(int64_t n, int64_t d) {
  at::Tensor x = torch::randn({n, d});
  return x / x.norm(2, 1, true);
}

TEST(TopK, ChunkedEqualsFullSort) {
  torch::manual_seed(1);
  const at::Tensor db = Normalized(1000, 32), q = Normalized(37, 32);
  const at::Tensor full = q.matmul(db.t());
  const auto [ref_s, ref_i] = full.sort(1, true);
  for (int64_t chunk : {7, 100, 5000}) {
    TopKOptions o;
    o.db_chunk = chunk;
    o.query_chunk = 5;
    const TopK r = TopKInnerProduct(q, db, 10, o);
    ASSERT_EQ(r.indices.sizes(), (std::vector<int64_t>{37, 10}));
    EXPECT_TRUE(at::equal(r.indices, ref_i.narrow(1, 0, 10))) << "chunk " << chunk;
    EXPECT_TRUE(at::allclose(r.scores, ref_s.narrow(1, 0, 10), 1e-6, 1e-6));
  }
  // k larger than the database is clamped; float16 databases are read block by block.
  const TopK all = TopKInnerProduct(q, db.narrow(0, 0, 4).to(torch::kHalf), 10);
  EXPECT_EQ(all.indices.size(1), 4);
  EXPECT_THROW(TopKInnerProduct(q, Normalized(5, 31), 1), rim::Error);
}

TEST(TopK, TiesKeepTheLowerIndexFirst) {
  const at::Tensor db = torch::tensor({{1.f, 0.f}, {0.f, 1.f}, {1.f, 0.f}, {1.f, 0.f}});
  TopKOptions o;
  o.db_chunk = 2;
  const TopK r = TopKInnerProduct(torch::tensor({{1.f, 0.f}}), db, 3, o);
  EXPECT_EQ(r.indices[0][0].item<int64_t>(), 0);
  EXPECT_EQ(r.indices[0][1].item<int64_t>(), 2);
  EXPECT_EQ(r.indices[0][2].item<int64_t>(), 3);
}

PartData MakePart(int64_t first, int64_t n) {
  PartData p;
  for (int64_t v = first; v < first + n; ++v) {
    const int64_t k = v % 3 + 1;  // 1..3 keypoints per view, view 5 gets none below
    const int64_t m = v == 5 ? 0 : k;
    p.views.push_back({torch::full({m, 2}, float(v)), torch::full({m}, float(v) / 10),
                       torch::full({m, 4}, float(-v))});
    p.globals.push_back(torch::full({8}, float(v)));
  }
  return p;
}

TEST(Index, RoundTripResumeAndIdentity) {
  const std::string dir = test::MakeTempDir("index") + "/idx";
  const IndexIdentity id{"sift", "abc", "{}"};
  {
    IndexWriter w(dir, id, 7, 3);
    ASSERT_EQ(w.num_parts(), 3);
    w.WritePart(0, MakePart(0, 3), false);
    w.WritePart(1, MakePart(3, 3), true);
    // "killed" before the last part: the index is incomplete and refuses to open.
  }
  EXPECT_THROW(DatabaseIndex::Open(dir, id), rim::Error);
  {
    IndexWriter w(dir, id, 7, 3);
    EXPECT_TRUE(w.HasPart(0));
    EXPECT_TRUE(w.HasPart(1));
    EXPECT_FALSE(w.HasPart(2));
    w.WritePart(2, MakePart(6, 1), false);
    w.Finish();
  }
  const DatabaseIndex index = DatabaseIndex::Open(dir, id);
  ASSERT_EQ(index.size(), 7);
  EXPECT_EQ(index.global().sizes(), (std::vector<int64_t>{7, 8}));
  for (int64_t v = 0; v < 7; ++v) {
    EXPECT_EQ(index.global()[v][0].item<float>(), float(v));
    const ViewFeatures f = index.View(v);
    const int64_t m = v == 5 ? 0 : v % 3 + 1;
    ASSERT_EQ(f.keypoints.size(0), m) << v;
    if (m == 0) continue;
    EXPECT_EQ(f.keypoints[m - 1][1].item<float>(), float(v));
    EXPECT_NEAR(f.scores[0].item<float>(), v / 10.0, 1e-6);
    EXPECT_EQ(f.descriptors.scalar_type(), v >= 3 && v < 6 ? torch::kHalf : torch::kFloat);
    EXPECT_EQ(f.descriptors[0][3].item<float>(), float(-v));
  }
  // Zero-copy: the view's tensors alias the mapped part file, not a heap copy per call.
  EXPECT_EQ(index.View(1).keypoints.data_ptr(), index.View(1).keypoints.data_ptr());
  // Another model is refused, naming both.
  try {
    DatabaseIndex::Open(dir, {"sift", "other", ""});
    FAIL() << "a mismatched model must be refused";
  } catch (const rim::Error& e) {
    EXPECT_NE(std::string(e.what()).find("abc"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("other"), std::string::npos) << e.what();
  }
  // A build for another model does not silently mix parts.
  EXPECT_THROW(IndexWriter(dir, {"sift", "other", ""}, 7, 3), rim::Error);
  IndexWriter fresh(dir, {"sift", "other", ""}, 7, 3, /*overwrite=*/true);
  EXPECT_FALSE(fresh.HasPart(0));
}

TEST(Index, FingerprintsDifferWithWeights) {
  const at::Tensor a = torch::ones({3}), b = torch::ones({3}) * 2;
  EXPECT_EQ(FingerprintTensors({{"w", a}}, "c"), FingerprintTensors({{"w", a.clone()}}, "c"));
  EXPECT_NE(FingerprintTensors({{"w", a}}, "c"), FingerprintTensors({{"w", b}}, "c"));
  EXPECT_NE(FingerprintTensors({{"w", a}}, "c"), FingerprintTensors({{"w", a}}, "d"));
  EXPECT_EQ(Fingerprint(""), "cbf29ce484222325");  // FNV-1a offset basis
}

}  // namespace
}  // namespace rim::retrieval
