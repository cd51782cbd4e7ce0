// Overlapping view pairs with exact dense correspondences (for teacher training on rendered
// correspondences): the pair sampler behind `rim pairs` and the pairs file the teacher reads.
//
// Candidates are all reference-reference pairs of one or more databases and/or every simulated
// query (a query set rendered by `rim queries`, whose coordinate maps are coords/<id>.rcm beside
// queries.csv) with every reference view. A candidate is kept when its viewpoint gap is inside the
// bounds — camera-centre distance in [min_distance_m, max_distance_m] and relative rotation angle
// (the full angle of cam_a_from_cam_b: tilt and in-plane rotation together, which bounds what an
// upright descriptor must bridge) in [min_angle_deg, max_angle_deg] — and its overlap, the smaller
// of the two directions' visible fractions (correspondence.h) estimated on coarse resampled depth
// maps, is in [min_overlap, max_overlap]. Optional seeded caps per view and in total.
//
// Pairs file (CSV): id_a, image_a, coords_a, id_b, image_b, coords_b, overlap, overlap_ab,
// overlap_ba, angle_deg, distance_m; paths relative to the file's folder.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "data/db/correspondence.h"
#include "data/geo/rigid3.h"

namespace rim {

// A view that can be paired: an image and its coordinate map.
struct PairView {
  std::string id;
  std::string image;   // path (absolute, or relative to the working directory)
  std::string coords;  // .rcm path
  Rigid3d ecef_from_cam;
  bool query = false;  // from a query set
};

// The views of a reference database folder.
std::vector<PairView> DatabasePairViews(const std::string& db_dir);
// The images of a query set with ground-truth poses and coordinate maps (coords/<id>.rcm beside
// queries.csv, written by `rim queries`); a query without either is an error naming it.
std::vector<PairView> QueryPairViews(const std::string& queries_csv);

struct PairOptions {
  double min_overlap = 0.3, max_overlap = 1.0;      // min of both directions' visible fractions
  double min_angle_deg = 0, max_angle_deg = 45;     // relative rotation angle
  double min_distance_m = 0, max_distance_m = 300;  // camera-centre distance
  int overlap_width = 64;          // width of the coarse depth maps the overlap is estimated on
  int max_pairs_per_view = 0;      // keep at most this many pairs per first view (0: all)
  int64_t max_pairs = 0;           // keep at most this many pairs in total (0: all)
  uint64_t seed = 0;               // of the caps' random choice
  CorrespondenceOptions geometry;  // visibility test (its stride applies to the coarse maps)
  bool progress = true;
  void Check() const;
};

struct ViewPair {
  size_t a = 0, b = 0;  // indices into the first and second view lists
  double overlap_ab = 0, overlap_ba = 0;
  double angle_deg = 0, distance_m = 0;
  double overlap() const { return overlap_ab < overlap_ba ? overlap_ab : overlap_ba; }
};

struct PairReport {
  int64_t candidates = 0;      // pairs considered
  int64_t within_gap = 0;      // inside the viewpoint-gap bounds (overlap computed for these)
  int64_t within_overlap = 0;  // also inside the overlap bounds (before the caps)
  double seconds = 0;
};

// Pairs between `first` and `second`. With `same_set` (second == first) only a < b is considered.
std::vector<ViewPair> SamplePairs(const std::vector<PairView>& first,
                                  const std::vector<PairView>& second, bool same_set,
                                  const PairOptions& options, PairReport* report = nullptr);

// One row of a pairs file, paths resolved against the file's folder.
struct PairRow {
  std::string id_a, image_a, coords_a, id_b, image_b, coords_b;
  double overlap = 0, overlap_ab = 0, overlap_ba = 0, angle_deg = 0, distance_m = 0;
};

// Rows from (first[a], second[b]) pairs; paths are kept as given (WritePairsCsv relativises).
std::vector<PairRow> MakePairRows(const std::vector<PairView>& first,
                                  const std::vector<PairView>& second,
                                  const std::vector<ViewPair>& pairs);
void WritePairsCsv(const std::string& path, const std::vector<PairRow>& rows);  // atomic
// Paths are resolved against the file's folder. Refused, naming the row: a path outside every
// reference database and query set (no folder above it holds views.csv or queries.csv), an image
// column naming a coordinate map (.rcm) or a coords column naming anything else, a view paired
// with itself, and a row repeating an earlier (image_a, image_b).
std::vector<PairRow> ReadPairsCsv(const std::string& path);

}  // namespace rim
