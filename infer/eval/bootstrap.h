// Bootstrap confidence intervals of per-query success rates (Efron's percentile bootstrap): the
// queries are resampled with replacement, the rate recomputed on each resample, and the interval
// is the (1 - level) / 2 and (1 + level) / 2 quantiles of the resampled rates. A paired interval
// of a difference resamples the same queries for both sides, so a query that both pipelines (or
// both orders) get right or both get wrong moves neither; only the discordant queries count.
// Resampling is seeded and its draws are this file's own (not the standard library's
// distributions), so an interval is the same number on every machine.
#pragma once

#include <cstdint>
#include <vector>

namespace rim::eval {

struct BootstrapOptions {
  int resamples = 1000;
  double level = 0.95;
  uint64_t seed = 0;
};

struct Interval {
  double value = 0;  // the rate (or difference) on the queries as they are
  double lo = 0, hi = 0;
};

// Resampled query indices: resamples x n, draw b holding n indices in [0, n).
std::vector<std::vector<uint32_t>> BootstrapDraws(size_t n, const BootstrapOptions& options);

// Interval of the mean of `hits` (0 / 1 per query) over the draws (each of hits.size() indices).
Interval BootstrapRate(const std::vector<uint8_t>& hits,
                       const std::vector<std::vector<uint32_t>>& draws, double level);

// Paired interval of mean(b) - mean(a), a and b per query over the same queries.
Interval PairedBootstrapDifference(const std::vector<uint8_t>& a, const std::vector<uint8_t>& b,
                                   const std::vector<std::vector<uint32_t>>& draws, double level);

// The q-quantile (q in [0, 1]) of v by linear interpolation between order statistics (the
// definition of numpy's default); NaN when v is empty.
double Quantile(std::vector<double> v, double q);

}  // namespace rim::eval
