// One-shot offline hard-negative mining (RIM paper, Section 3.3 "Stage 2" and Algorithm A.1).
//
// The gallery is encoded once with the Stage-1 retriever. For every anchor a:
//   N_a = the Top-M gallery views by cosine similarity to a (the anchor itself excluded);
//   every n in N_a with ||t_a - t_n|| > tau_d and cos(V_a, V_n) > tau_s is a hard negative;
//   it is paired with a co-located positive p, ||t_a - t_p|| < tau_d / 3.
// Positive choice rule (the paper leaves it open): among the gallery views within tau_d / 3 of the
// anchor, the one MOST similar to the anchor (ties: lowest index). Anchors with a hard negative
// but no co-located positive are counted (`anchors_without_positive`) and produce no triplet.
//
// Memory is bounded: similarities are computed for a chunk of anchors against a chunk of the
// gallery at a time, keeping a running Top-M, so a 50,000 x 8448 gallery never needs its full
// similarity matrix. Positives are found through a spatial hash of the gallery positions.
#pragma once

#include <ATen/core/Tensor.h>

#include <Eigen/Core>
#include <functional>
#include <string>
#include <vector>

namespace rim::mining {

struct MiningOptions {
  int top_m = 20;                // Top-M cap of the neighbour list
  double tau_d = 50.0;           // metres: a negative is farther than this (3D)
  double tau_s = 0.5;            // cosine: a negative is more similar than this
  int64_t anchor_chunk = 256;    // anchors per similarity block
  int64_t gallery_chunk = 8192;  // gallery views per similarity block
  // When anchors are themselves gallery views, skip the gallery view with the same index.
  bool anchors_in_gallery = false;
  void Check() const;
};

struct Triplet {
  int64_t anchor = -1;       // anchor index
  int64_t positive = -1;     // gallery index
  int64_t negative = -1;     // gallery index
  float cos_negative = 0;    // cos(V_a, V_n)
  float cos_positive = 0;    // cos(V_a, V_p)
  double dist_negative = 0;  // ||t_a - t_n|| (m)
  double dist_positive = 0;  // ||t_a - t_p|| (m)
};

struct MiningReport {
  std::vector<Triplet> triplets;
  int64_t anchors = 0;
  int64_t anchors_with_negatives = 0;    // anchors with >= 1 negative passing both rules
  int64_t anchors_without_positive = 0;  // of those, anchors with no co-located positive
  double seconds = 0;
};

// anchors (A, D), gallery (G, D): descriptors (normalised here; any float dtype, any device).
// Positions in metres in one Cartesian frame (ECEF or ENU). `progress(done, total)` is called
// after each anchor chunk when given.
MiningReport MineHardNegatives(const at::Tensor& anchor_descriptors,
                               const std::vector<Eigen::Vector3d>& anchor_positions,
                               const at::Tensor& gallery_descriptors,
                               const std::vector<Eigen::Vector3d>& gallery_positions,
                               const MiningOptions& options,
                               const std::function<void(int64_t, int64_t)>& progress = {});

// Triplet file: CSV with a header (anchor, positive, negative, their names, cosines, distances),
// written atomically. Names are looked up by index.
void WriteTripletsCsv(const std::string& path, const MiningReport& report,
                      const std::vector<std::string>& anchor_names,
                      const std::vector<std::string>& gallery_names);
std::vector<Triplet> ReadTripletsCsv(const std::string& path);

}  // namespace rim::mining
