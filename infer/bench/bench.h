// Benchmark of the SALAD retriever (paper Section 4.5, "Latency and Efficiency"): the VPR model
// (ViT-B/14 + SALAD by default) with random weights at 322x322, for each batch size a warm-up and
// then the median of N timed forward passes under InferenceMode, plus the process's peak RSS; and,
// in the same run, SALAD's matrix-product aggregation against the official materialising one.
#pragma once

#include <c10/core/Device.h>

#include <cstdint>
#include <string>
#include <vector>

#include "infer/core/precision.h"

namespace rim::bench {

struct BenchOptions {
  std::string model = "paper";     // VprModelConfig preset ("paper" = dino_salad, "tiny", ...)
  int size = 322;                  // square input side (multiple of 14)
  std::vector<int> batches{1, 8};  // batch sizes, timed in this order
  int warmup = 1;                  // untimed passes per batch size
  int runs = 5;                    // timed passes per batch size (median reported)
  c10::Device device = c10::kCPU;
  Precision precision = Precision::kFloat32;  // autocast, infer/core/precision.h
  bool compare_aggregation = true;            // time AggregateMatmul vs AggregateMaterialised
  int aggregation_batch = 8;                  // batch of that comparison
  void Check() const;
};

struct BatchTiming {
  int batch = 0;
  double median_ms = 0;  // per forward pass
  double min_ms = 0;
  double max_ms = 0;
  double images_per_s = 0;  // batch / median
};

struct BenchReport {
  std::string runtime;  // RuntimeSummary(): LibTorch, threads, BLAS, allocator
  std::string device;
  std::string model;
  int64_t num_parameters = 0;
  std::string precision = "fp32";
  // bf16 only: the lowest cosine between a descriptor and its float32 counterpart (first batch).
  double min_cosine_to_fp32 = 1;
  std::vector<BatchTiming> timings;
  int64_t peak_rss_bytes = 0;  // VmHWM after the model runs (before the comparison)
  // Aggregation comparison (features of a 322x322 input: N = 23 * 23).
  double aggregation_matmul_ms = 0;
  double aggregation_materialised_ms = 0;
  double aggregation_max_abs_diff = 0;
  int64_t peak_rss_after_comparison_bytes = 0;
};

BenchReport RunBench(const BenchOptions& options);
// Human-readable table.
std::string FormatReport(const BenchReport& report);

}  // namespace rim::bench
