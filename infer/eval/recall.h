// Retrieval recall as the paper reports it (Section 4.1; Tables 2-3 and the supplementary XY
// tables): a query counts as found at K and radius r when one of its Top-K database views lies
// within r metres of the query's true camera position. Distances are measured in the ENU frame at
// the area origin, in 3D and in the horizontal plane (XY, ignoring the up axis).
#pragma once

#include <ATen/core/Tensor.h>

#include <Eigen/Core>
#include <map>
#include <string>
#include <vector>

namespace rim::eval {

struct RecallOptions {
  std::vector<int> ks = {1, 5, 10};
  std::vector<double> radii_m = {25.0, 50.0};
};

// Recall in [0, 1] keyed "R@<k>/<r>m/3d" and "R@<k>/<r>m/xy", e.g. "R@1/25m/3d".
using RecallTable = std::map<std::string, double>;

// ranked (Q, >= max k) int64 database indices, best first; positions in ENU metres.
RecallTable RecallFromRanking(const at::Tensor& ranked,
                              const std::vector<Eigen::Vector3d>& query_enu,
                              const std::vector<Eigen::Vector3d>& db_enu,
                              const RecallOptions& options = {});

// Top-K by inner product of L2-normalised descriptors, exact, in chunks of `chunk` queries.
at::Tensor RankByInnerProduct(const at::Tensor& query_descriptors, const at::Tensor& db_descriptors,
                              int64_t k, int64_t chunk = 1024);

std::string RecallKey(int k, double radius_m, bool xy);

}  // namespace rim::eval
