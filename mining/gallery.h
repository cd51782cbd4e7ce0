// The images and positions that mining (`rim mine`) and Stage 2 (`rim train stage2`) index: the
// anchors of a query set and the views of reference databases, in the order the triplet file's
// indices refer to.
#pragma once

#include <Eigen/Core>
#include <string>
#include <vector>

namespace rim::mining {

struct Gallery {
  std::vector<std::string> images;
  std::vector<Eigen::Vector3d> positions;  // ECEF
};

// The queries of a queries.csv, each with its ground-truth pose (a query without one is an error).
Gallery QueryImages(const std::string& csv);

// The views of one or more database folders, in the order given (e.g. the reference grid, then
// the pose-near positives so that every anchor has a co-located positive).
Gallery DbImages(const std::vector<std::string>& dirs);

}  // namespace rim::mining
