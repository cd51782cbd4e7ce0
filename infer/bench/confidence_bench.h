// What the per-pose confidence costs a query (issue 31: "under 1 ms"): `rim bench --confidence`
// times, one query at a time, what rim localize --calibration adds to a localized query:
//   - the PnP inliers' bounding box (the min / max pass the localizer makes over the inliers'
//     query points for the inlier_bbox_fraction feature),
//   - localize::ExtractConfidenceFeatures (the eleven statistics of the result; the Top-1 view's
//     camera centre from a database manifest of --views rows),
//   - Calibration::Probability (standardisation, dot product, isotonic binary search).
// The results are synthetic (no data needed): K re-ranked candidates with random scores and
// inliers, random PnP statistics and poses near random database views; the calibration is fitted
// by localize::FitCalibration on such results labelled by a planted logistic model, so its
// isotonic map has a realistic number of breakpoints. Benchmarks, never timed tests.
#pragma once

#include <cstdint>
#include <string>

namespace rim::bench {

struct ConfidenceBenchOptions {
  int queries = 10000;            // timed queries per run
  int runs = 5;                   // runs (the report's figures: median over runs)
  int warmup = 1000;              // untimed queries first
  int64_t views = 17400;          // database manifest rows (the paper's gallery)
  int k = 5;                      // re-ranked candidates per query
  int inliers = 500;              // PnP inliers per query (the bounding-box pass)
  int calibration_queries = 300;  // synthetic calibration flight the model is fitted on
  uint64_t seed = 0;
  void Check() const;
};

struct ConfidenceBenchReport {
  int queries = 0, runs = 0, warmup = 0;
  int64_t views = 0;
  int k = 0, inliers = 0;
  int isotonic_breakpoints = 0;
  // Per query, microseconds: the mean over a run's queries (median over runs) of each step and of
  // their sum, and the median, 99th and 99.9th percentiles and maximum of the per-query sums over
  // all runs (on a shared machine the maximum is a preemption, not the work).
  double bbox_us = 0, features_us = 0, probability_us = 0, total_us = 0;
  double median_us = 0, p99_us = 0, p999_us = 0, max_us = 0;
};

ConfidenceBenchReport RunConfidenceBench(const ConfidenceBenchOptions& options);
std::string FormatConfidenceBenchReport(const ConfidenceBenchReport& report);

}  // namespace rim::bench
