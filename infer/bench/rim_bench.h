// Benchmark of the RIM inference graph (paper Section 3.4,
// "Single-pass inference and computational cost"): at each input size, batch 1, random weights of
// the paper shapes, the median time and the peak memory of
//   the DeDoDe detector L (forward + top-k), the student's VGG19-BN stream, the student decoder
//   (on given VGG maps and tokens), the DeDoDe-G teacher (VGG19-BN + DINOv2-L/14 + decoder),
//   the dual-softmax matcher (N x N keypoints), the whole RimModel forward (global + dense +
//   keypoints + descriptors: one DINOv2-B pass) and the separate pipeline SALAD + detector L +
//   descriptor G (two backbones).
// Peak memory: the process's peak RSS (VmHWM) reset before each item (/proc/self/clear_refs), so
// it includes the weights resident at that point.
#pragma once

#include <c10/core/Device.h>

#include <cstdint>
#include <string>
#include <vector>

#include "infer/core/precision.h"

namespace rim::bench {

struct RimBenchOptions {
  std::vector<int> sizes{322, 518};  // square input sides (multiples of 14)
  int64_t num_keypoints = 2000;      // detector top-k and matcher size
  int warmup = 1;                    // untimed passes per item
  int runs = 3;                      // timed passes per item (median reported)
  bool fold_batch_norm = false;      // fold the VGG streams' BatchNorms into their convs
  bool teacher = true;               // include DeDoDe-G and the separate pipeline (ViT-L: slow)
  c10::Device device = c10::kCPU;
  Precision precision = Precision::kFloat32;  // autocast
  void Check() const;
};

struct RimBenchItem {
  int size = 0;
  std::string name;
  double median_ms = 0;
  int64_t peak_rss_bytes = 0;  // -1 when the peak could not be reset
};

struct RimBenchReport {
  std::string runtime;  // LibTorch, threads, BLAS library actually loaded, allocator
  std::vector<RimBenchItem> items;
};

RimBenchReport RunRimBench(const RimBenchOptions& options);
std::string FormatRimBenchReport(const RimBenchReport& report);

}  // namespace rim::bench
