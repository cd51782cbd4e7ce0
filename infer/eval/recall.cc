#include "infer/eval/recall.h"

#include <torch/torch.h>

#include <cmath>

#include "data/core/check.h"

namespace rim::eval {

std::string RecallKey(int k, double radius_m, bool xy) {
  char buf[64];
  std::snprintf(buf, sizeof(buf), "R@%d/%gm/%s", k, radius_m, xy ? "xy" : "3d");
  return buf;
}

at::Tensor RankByInnerProduct(const at::Tensor& query_descriptors, const at::Tensor& db_descriptors,
                              int64_t k, int64_t chunk) {
  RIM_CHECK(query_descriptors.dim() == 2 && db_descriptors.dim() == 2 &&
            query_descriptors.size(1) == db_descriptors.size(1))
      << "retrieval needs (Q, D) and (N, D) descriptors, got " << query_descriptors.sizes()
      << " and " << db_descriptors.sizes();
  RIM_CHECK(db_descriptors.size(0) > 0) << "retrieval: the database is empty";
  RIM_CHECK(k > 0 && chunk > 0) << "retrieval: k and chunk must be positive";
  torch::NoGradGuard no_grad;
  k = std::min<int64_t>(k, db_descriptors.size(0));
  at::Tensor db = db_descriptors.to(torch::kFloat);
  db = db / db.norm(2, 1, true).clamp_min(1e-12);
  std::vector<at::Tensor> parts;
  for (int64_t q0 = 0; q0 < query_descriptors.size(0); q0 += chunk) {
    at::Tensor q = query_descriptors.narrow(0, q0, std::min(chunk, query_descriptors.size(0) - q0))
                       .to(db.device())
                       .to(torch::kFloat);
    q = q / q.norm(2, 1, true).clamp_min(1e-12);
    parts.push_back(std::get<1>(q.matmul(db.t()).topk(k, 1)).to(torch::kCPU));
  }
  if (parts.empty()) return torch::empty({0, k}, torch::kLong);
  return torch::cat(parts, 0);
}

RecallTable RecallFromRanking(const at::Tensor& ranked,
                              const std::vector<Eigen::Vector3d>& query_enu,
                              const std::vector<Eigen::Vector3d>& db_enu,
                              const RecallOptions& options) {
  RIM_CHECK(ranked.dim() == 2 && ranked.size(0) == int64_t(query_enu.size()))
      << "recall: ranking " << ranked.sizes() << " for " << query_enu.size() << " queries";
  at::Tensor r = ranked.to(torch::kCPU).to(torch::kLong).contiguous();
  auto acc = r.accessor<int64_t, 2>();
  RecallTable table;
  const int64_t nq = r.size(0);
  for (int k : options.ks) {
    for (double radius : options.radii_m) {
      for (bool xy : {false, true}) {
        int64_t found = 0;
        for (int64_t q = 0; q < nq; ++q) {
          for (int64_t j = 0; j < std::min<int64_t>(k, r.size(1)); ++j) {
            const int64_t i = acc[q][j];
            RIM_CHECK(i >= 0 && i < int64_t(db_enu.size()))
                << "recall: database index " << i << " out of range";
            Eigen::Vector3d d = db_enu[size_t(i)] - query_enu[size_t(q)];
            if (xy) d.z() = 0;
            if (d.norm() <= radius) {
              ++found;
              break;
            }
          }
        }
        table[RecallKey(k, radius, xy)] = nq > 0 ? double(found) / double(nq) : 0.0;
      }
    }
  }
  return table;
}

}  // namespace rim::eval
