// Per-query latency as the paper measures it (Section 4.5): one query at a time after three
// warm-ups, 322 x 322, 2,000 keypoints, Top-K over a brute-force index of 17,400 8448-d views,
// K dual-softmax matchings against the candidates' cached features, K USAC-MAGSAC verifications
// and one RANSAC-PnP, for the RIM path (one shared backbone pass) and the separate path (SALAD +
// DeDoDe detector L + descriptor G, two backbones). Random weights of the paper shapes.
// Two figures per path and K: the end-to-end median of our per-query totals (every stage, the
// input preparation and the PnP included), and the paper protocol's: the mean over the timed
// queries of encoding without the input preparation, gallery search, matching and USAC-MAGSAC
// (no I/O, resize or final PnP). The paper averages 100 queries (--queries 100, the default).
//
// Every stage calls what `rim localize` calls (localize::MakeBackend's Extract and Match,
// retrieval::TopKInnerProduct, verify::VerifyFundamental, verify::SolvePnp). The database is
// synthetic so the bench needs no data: random unit global descriptors, and for the retrieved
// candidates features made from the query's own keypoints and descriptors: candidate i sees a
// fraction 0.5 / (i + 1) of the query keypoints through a second camera over a ground plane
// (0.5 px noise, descriptors = query descriptor + noise), the rest are random points with random
// descriptors (the query's own descriptors are replaced by random unit vectors after the timed
// encoding: random weights make them nearly parallel); the top-1's inliers are lifted to the plane
// for PnP. The timings thus include realistic match counts and RANSAC work rather than an empty or
// perfect problem.
#pragma once

#include <c10/core/Device.h>

#include <cstdint>
#include <string>
#include <vector>

#include "infer/core/precision.h"

namespace rim::bench {

struct QueryBenchOptions {
  std::string preset = "paper";    // model shapes: "paper" or "tiny" (tests)
  int size = 322;                  // square network input
  int64_t num_keypoints = 2000;    // per image
  int64_t views = 17400;           // database size (global descriptors)
  std::vector<int> ks{5, 10, 20};  // candidates re-ranked
  int warmup = 3;                  // untimed queries per path (the paper: 3)
  int queries = 100;               // timed queries per path (the paper: 100)
  bool separate = true;            // also time SALAD + DeDoDe-G (ViT-L: slow)
  c10::Device device = c10::kCPU;
  Precision precision = Precision::kFloat32;  // networks (autocast)
  void Check() const;
};

struct QueryStageTimes {
  std::string path;  // "rim" or "separate"
  int k = 0;
  // Medians over the timed queries (ms).
  double encode_ms = 0, retrieval_ms = 0, matching_ms = 0, verification_ms = 0, pnp_ms = 0;
  double total_ms = 0;       // median of the per-query totals (end to end)
  double preprocess_ms = 0;  // median input preparation (inside encode_ms)
  double paper_ms =
      0;  // the paper protocol: mean of encode - preprocess + retrieval + matching + verification
  int queries = 0, warmup = 0;
  double matches = 0, inliers = 0;  // median matches and fundamental inliers of the top-1
  bool pose_ok = false;             // PnP returned a pose on every timed query
};

struct QueryBenchReport {
  std::string runtime;
  std::vector<QueryStageTimes> rows;
};

QueryBenchReport RunQueryBench(const QueryBenchOptions& options);
// A table laid out like the paper's latency table (per path and K: each stage's median, the
// end-to-end median and the paper protocol's figure), then per K the separate / RIM ratios of the
// two paths timed in this run; no figure measured elsewhere is printed or compared against.
std::string FormatQueryBenchReport(const QueryBenchReport& report);

}  // namespace rim::bench
