#include "infer/retrieval/topk.h"

#include <torch/torch.h>

#include "data/core/check.h"

namespace rim::retrieval {

void TopKOptions::Check() const {
  RIM_CHECK(query_chunk > 0 && db_chunk > 0)
      << "top-k: chunk sizes must be positive, got " << query_chunk << " and " << db_chunk;
}

namespace {

// Sorts (score desc, index asc) so ties are deterministic.
void SortRows(at::Tensor& scores, at::Tensor& indices) {
  // Stable sort by index first, then stable sort by score descending.
  at::Tensor by_index = std::get<1>(indices.sort(/*stable=*/true, 1, false));
  scores = scores.gather(1, by_index);
  indices = indices.gather(1, by_index);
  at::Tensor by_score = std::get<1>(scores.sort(/*stable=*/true, 1, true));
  scores = scores.gather(1, by_score);
  indices = indices.gather(1, by_score);
}

}  // namespace

TopK TopKInnerProduct(const at::Tensor& queries, const at::Tensor& database, int64_t k,
                      const TopKOptions& options) {
  options.Check();
  RIM_CHECK(queries.dim() == 2 && database.dim() == 2 && queries.size(1) == database.size(1))
      << "top-k: needs (Q, D) queries and (N, D) database descriptors, got " << queries.sizes()
      << " and " << database.sizes();
  RIM_CHECK(database.size(0) > 0) << "top-k: the database is empty";
  RIM_CHECK_GT(k, 0) << "top-k: k must be positive";
  torch::NoGradGuard no_grad;
  const int64_t n = database.size(0), nq = queries.size(0);
  k = std::min(k, n);
  std::vector<at::Tensor> all_scores, all_indices;
  for (int64_t q0 = 0; q0 < nq; q0 += options.query_chunk) {
    const at::Tensor q = queries.narrow(0, q0, std::min(options.query_chunk, nq - q0))
                             .to(database.device(), torch::kFloat);
    at::Tensor best_s, best_i;
    for (int64_t d0 = 0; d0 < n; d0 += options.db_chunk) {
      const int64_t len = std::min(options.db_chunk, n - d0);
      const at::Tensor block = database.narrow(0, d0, len).to(torch::kFloat);
      const at::Tensor s = q.matmul(block.t());
      auto [ts, ti] = s.topk(std::min(k, len), 1);
      ti = ti + d0;
      if (best_s.defined()) {
        at::Tensor cs = torch::cat({best_s, ts}, 1), ci = torch::cat({best_i, ti}, 1);
        auto [ms, pos] = cs.topk(k, 1);
        best_s = ms;
        best_i = ci.gather(1, pos);
      } else {
        best_s = ts;
        best_i = ti;
      }
    }
    SortRows(best_s, best_i);
    all_scores.push_back(best_s.cpu());
    all_indices.push_back(best_i.cpu());
  }
  TopK r;
  if (all_scores.empty()) {
    r.scores = torch::empty({0, k}, torch::kFloat);
    r.indices = torch::empty({0, k}, torch::kLong);
  } else {
    r.scores = torch::cat(all_scores, 0);
    r.indices = torch::cat(all_indices, 0);
  }
  return r;
}

}  // namespace rim::retrieval
