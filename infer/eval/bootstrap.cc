#include "infer/eval/bootstrap.h"

#include <algorithm>
#include <cmath>

#include "data/core/check.h"

namespace rim::eval {
namespace {

// SplitMix64 (Steele, Lea and Flood 2014): a fixed, portable 64-bit sequence for a seed.
uint64_t SplitMix(uint64_t& state) {
  uint64_t z = (state += 0x9E3779B97F4A7C15ull);
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  return z ^ (z >> 31);
}

// Lemire's multiply-shift map of a 64-bit draw onto [0, n) (its bias, below n / 2^64, is far
// under the bootstrap's own resolution).
uint32_t Below(uint64_t& state, size_t n) {
  return static_cast<uint32_t>((static_cast<unsigned __int128>(SplitMix(state)) * n) >> 64);
}

void CheckLevel(double level) {
  RIM_CHECK(std::isfinite(level) && level > 0 && level < 1)
      << "bootstrap: level must be in (0, 1), got " << level;
}

double Mean(const std::vector<uint8_t>& v) {
  if (v.empty()) return NAN;
  double s = 0;
  for (uint8_t x : v) s += x;
  return s / static_cast<double>(v.size());
}

Interval FromSamples(double value, std::vector<double> samples, double level) {
  Interval out;
  out.value = value;
  out.lo = Quantile(samples, (1 - level) / 2);
  out.hi = Quantile(std::move(samples), (1 + level) / 2);
  return out;
}

}  // namespace

double Quantile(std::vector<double> v, double q) {
  if (v.empty()) return NAN;
  std::sort(v.begin(), v.end());
  const double pos = std::clamp(q, 0.0, 1.0) * static_cast<double>(v.size() - 1);
  const size_t i = static_cast<size_t>(std::floor(pos));
  const size_t j = std::min(i + 1, v.size() - 1);
  return v[i] + (pos - static_cast<double>(i)) * (v[j] - v[i]);
}

std::vector<std::vector<uint32_t>> BootstrapDraws(size_t n, const BootstrapOptions& options) {
  RIM_CHECK(options.resamples >= 1)
      << "bootstrap: resamples must be >= 1, got " << options.resamples;
  RIM_CHECK(n < (size_t(1) << 32)) << "bootstrap: " << n << " queries is too many";
  CheckLevel(options.level);
  uint64_t state = options.seed;
  std::vector<std::vector<uint32_t>> draws(options.resamples, std::vector<uint32_t>(n));
  for (auto& d : draws)
    for (auto& i : d) i = Below(state, n);
  return draws;
}

namespace {

// The interval of the mean of per-query `values` over the draws; `value` is the figure reported
// for the queries as they are.
Interval ResampledMean(double value, const std::vector<double>& values,
                       const std::vector<std::vector<uint32_t>>& draws, double level) {
  std::vector<double> samples;
  samples.reserve(draws.size());
  for (const auto& d : draws) {
    RIM_CHECK_EQ(d.size(), values.size()) << "bootstrap: draws of another query count";
    double s = 0;
    for (uint32_t i : d) s += values[i];
    samples.push_back(s / static_cast<double>(d.size()));
  }
  return FromSamples(value, std::move(samples), level);
}

}  // namespace

Interval BootstrapRate(const std::vector<uint8_t>& hits,
                       const std::vector<std::vector<uint32_t>>& draws, double level) {
  CheckLevel(level);
  if (hits.empty()) return {NAN, NAN, NAN};
  return ResampledMean(Mean(hits), std::vector<double>(hits.begin(), hits.end()), draws, level);
}

Interval PairedBootstrapDifference(const std::vector<uint8_t>& a, const std::vector<uint8_t>& b,
                                   const std::vector<std::vector<uint32_t>>& draws, double level) {
  CheckLevel(level);
  RIM_CHECK_EQ(a.size(), b.size())
      << "paired bootstrap: " << a.size() << " against " << b.size() << " queries";
  if (a.empty()) return {NAN, NAN, NAN};
  std::vector<double> d(a.size());
  for (size_t i = 0; i < a.size(); ++i)
    d[i] = static_cast<double>(b[i]) - static_cast<double>(a[i]);
  return ResampledMean(Mean(b) - Mean(a), d, draws, level);
}

}  // namespace rim::eval
