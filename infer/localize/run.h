// Running the localizer over a query set and evaluating it (`rim localize`, `rim eval`).
#pragma once

#include <string>
#include <vector>

#include "data/db/database.h"
#include "data/db/queries.h"
#include "infer/eval/localization.h"
#include "infer/localize/localizer.h"

namespace rim::localize {

struct RunOptions {
  std::string queries_dir;  // folder with queries.csv (image paths relative to it)
  std::string out;          // JSON lines, one per query (empty: none)
  int limit = 0;            // first N queries only (0: all)
  bool progress = true;
};

// Localizes every query, writing each result line as soon as it is known (a crash-free run
// leaves one line per query; failures are lines with ok = false and a reason).
std::vector<QueryResult> RunQueries(Localizer& localizer, const std::vector<QueryRow>& queries,
                                    const RunOptions& options);

// The metrics' view of a result: candidate and pose positions in the area's ENU frame.
// Requires the ground truth.
eval::PoseRecord ToPoseRecord(const QueryResult& r, const ReferenceDb& db);

// The queries the latency runs time: `count` indices spread evenly over `available` queries
// (i * available / count), cycling when there are fewer queries than `count`. Deterministic.
std::vector<size_t> LatencySample(size_t available, int count);

// Latency per K, one query at a time: `warmup` untimed queries, then `num_queries` timed ones
// (LatencySample). Each summary has the end-to-end stage medians and the paper protocol's mean
// (eval::LatencySummary); the paper uses 3 warm-ups and 100 queries.
std::vector<eval::LatencySummary> MeasureLatency(Localizer& localizer,
                                                 const std::vector<QueryRow>& queries,
                                                 const std::string& queries_dir,
                                                 const std::vector<int>& ks, int warmup,
                                                 int num_queries, bool progress);

}  // namespace rim::localize
