#include "infer/retrieval/ann.h"

#include <torch/torch.h>

#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <filesystem>

#include "data/core/check.h"

#ifdef RIM_HAVE_FAISS
#include <faiss/IndexHNSW.h>
#include <faiss/impl/FaissException.h>
#include <faiss/index_io.h>
#endif

namespace rim::retrieval {

void AnnOptions::Check() const {
  RIM_CHECK(hnsw_m >= 4 && hnsw_m <= 256) << "HNSW degree must lie in 4..256, got " << hnsw_m;
  RIM_CHECK_GE(ef_construction, hnsw_m)
      << "ef_construction (" << ef_construction << ") must be >= the degree";
  RIM_CHECK_GE(ef_search, 1) << "ef_search must be positive";
}

std::string AnnPath(const std::string& index_dir) { return index_dir + "/ann-hnsw.faiss"; }

#ifdef RIM_HAVE_FAISS

struct AnnIndex::Impl {
  std::unique_ptr<faiss::IndexHNSWFlat> index;
};

bool AnnAvailable() { return true; }

AnnIndex AnnIndex::Build(const at::Tensor& database, const AnnOptions& o) {
  o.Check();
  RIM_CHECK(database.dim() == 2 && database.size(0) > 0 && database.size(1) > 0)
      << "ANN database must be a non-empty (N, D) matrix, got " << database.sizes();
  const at::Tensor x = database.to(torch::kCPU, torch::kFloat32).contiguous();
  RIM_CHECK(torch::isfinite(x).all().item<bool>()) << "ANN database holds non-finite descriptors";
  AnnIndex a;
  a.impl_ = std::make_shared<Impl>();
  a.impl_->index =
      std::make_unique<faiss::IndexHNSWFlat>(int(x.size(1)), o.hnsw_m, faiss::METRIC_INNER_PRODUCT);
  a.impl_->index->hnsw.efConstruction = o.ef_construction;
  a.impl_->index->hnsw.efSearch = o.ef_search;
  a.impl_->index->add(x.size(0), x.data_ptr<float>());
  return a;
}

AnnIndex AnnIndex::Load(const std::string& path, int64_t expected_rows, int64_t expected_dim) {
  RIM_CHECK(std::filesystem::is_regular_file(path))
      << "ANN index " << path << " does not exist (build it with rim index --ann)";
  std::unique_ptr<faiss::Index> idx;
  try {
    idx.reset(faiss::read_index(path.c_str()));
  } catch (const faiss::FaissException& e) {
    RIM_FAIL() << "cannot read ANN index " << path << ": not a FAISS index or corrupt (" << e.what()
               << ")";
  }
  auto* hnsw = dynamic_cast<faiss::IndexHNSWFlat*>(idx.get());
  RIM_CHECK(hnsw != nullptr) << "ANN index " << path << " is not an HNSW inner-product index";
  RIM_CHECK_EQ(hnsw->metric_type, faiss::METRIC_INNER_PRODUCT)
      << "ANN index " << path << " does not use inner products";
  RIM_CHECK(hnsw->ntotal == expected_rows && hnsw->d == expected_dim)
      << "ANN index " << path << " holds " << hnsw->ntotal << " x " << hnsw->d
      << " descriptors, the database index " << expected_rows << " x " << expected_dim
      << ": rebuild it with rim index --ann";
  AnnIndex a;
  a.impl_ = std::make_shared<Impl>();
  idx.release();
  a.impl_->index.reset(hnsw);
  return a;
}

void AnnIndex::Save(const std::string& path) const {
  const std::string tmp = path + ".tmp";
  try {
    faiss::write_index(impl_->index.get(), tmp.c_str());
  } catch (const faiss::FaissException& e) {
    std::remove(tmp.c_str());
    RIM_FAIL() << "cannot write ANN index " << path << ": " << e.what();
  }
  std::filesystem::rename(tmp, path);
}

TopK AnnIndex::Search(const at::Tensor& queries, int64_t k) const {
  RIM_CHECK(queries.dim() == 2 && queries.size(1) == dim())
      << "ANN queries must be (Q, " << dim() << "), got " << queries.sizes();
  k = std::min<int64_t>(k, size());
  RIM_CHECK_GT(k, 0) << "ANN search needs k > 0";
  const at::Tensor q = queries.to(torch::kCPU, torch::kFloat32).contiguous();
  at::Tensor scores = torch::empty({q.size(0), k}, torch::kFloat32);
  at::Tensor labels = torch::empty({q.size(0), k}, torch::kInt64);
  static_assert(sizeof(faiss::Index::idx_t) == sizeof(int64_t), "FAISS labels are 64-bit");
  impl_->index->search(q.size(0), q.data_ptr<float>(), k, scores.data_ptr<float>(),
                       reinterpret_cast<faiss::Index::idx_t*>(labels.data_ptr<int64_t>()));
  // Fewer than k reachable neighbours are reported as -1: keep such rows at the end.
  return {labels, scores};
}

void AnnIndex::set_ef_search(int ef) {
  RIM_CHECK_GE(ef, 1) << "ef_search must be positive";
  impl_->index->hnsw.efSearch = ef;
}

int64_t AnnIndex::size() const { return impl_->index->ntotal; }
int64_t AnnIndex::dim() const { return impl_->index->d; }

#else  // no FAISS in this build

struct AnnIndex::Impl {};
bool AnnAvailable() { return false; }
namespace {
[[noreturn]] void NoFaiss() {
  RIM_FAIL() << "this build has no FAISS: install libfaiss-dev (scripts/setup) and rebuild for the "
                "approximate index";
  std::abort();  // not reached: RIM_FAIL throws
}
}  // namespace
AnnIndex AnnIndex::Build(const at::Tensor&, const AnnOptions&) { NoFaiss(); }
AnnIndex AnnIndex::Load(const std::string&, int64_t, int64_t) { NoFaiss(); }
void AnnIndex::Save(const std::string&) const { NoFaiss(); }
TopK AnnIndex::Search(const at::Tensor&, int64_t) const { NoFaiss(); }
void AnnIndex::set_ef_search(int) { NoFaiss(); }
int64_t AnnIndex::size() const { return 0; }
int64_t AnnIndex::dim() const { return 0; }

#endif

}  // namespace rim::retrieval
