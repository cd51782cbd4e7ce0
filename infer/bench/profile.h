// Where the RIM encode spends its time (issue 32, item 1): the RimModel forward (global
// descriptor, dense map, detector top-k, sampled descriptors), its time (a light RecordFunction
// observer) and floating-point work (one pass under LibTorch's profiler) split by stage — the
// scopes the networks mark (RECORD_USER_SCOPE "rim::<stage>": DINOv2 patch embedding, attention and
// MLP blocks, SALAD, the VGG streams, the decoders, the detector's top-k, descriptor sampling) —
// and by top-level operator within them, beside what this machine's float32 and bfloat16 matrix
// products and 3x3 convolutions sustain measured in the same run, so each stage's GFLOP/s reads as
// a fraction of the machine's. FLOPs are LibTorch's own count (aten::mm/addmm/bmm/conv2d/mul/add: 2
// per multiply-add); the operators it does not count (softmax, layer norm, gathers) show their time
// with no GFLOP. A benchmark, never a timed test.
#pragma once

#include <c10/core/Device.h>

#include <cstdint>
#include <string>
#include <vector>

#include "infer/core/precision.h"

namespace rim::bench {

struct ProfileOptions {
  std::string preset = "paper";  // RimModel preset: paper | tiny (random weights)
  int size = 322;                // square input side (multiple of 14)
  int64_t num_keypoints = 2000;  // detector top-k
  int warmup = 1;                // unprofiled passes first
  int runs = 3;                  // profiled passes (the figures are per pass)
  int gemm_size = 2048;          // side of the square GEMMs measuring the machine (0: skip)
  c10::Device device = c10::kCPU;
  Precision precision = Precision::kFloat32;  // autocast of the profiled passes
  void Check() const;
};

// A machine figure: the best of a few runs of one product, in GFLOP/s.
struct MachineFigure {
  std::string what;
  double gflop_per_s = 0;
};

// A marked stage (path of nested scopes, "detector/vgg") or an operator within a stage.
struct ProfileRow {
  std::string name;
  int depth = 0;     // nesting of the stage (0: top level)
  double ms = 0;     // per pass, inclusive of nested stages
  double gflop = 0;  // per pass, inclusive
  double calls = 0;  // per pass
};

struct ProfileReport {
  std::string runtime;    // LibTorch, threads, BLAS, allocator, precision
  std::string precision;  // "fp32" | "bf16"
  std::string what;       // "RimModel paper 322x322, 2000 keypoints"
  std::vector<MachineFigure> machine;
  double total_ms = 0, total_gflop = 0;  // the whole forward, per pass (observed)
  double plain_ms = 0;                   // the same pass without any observer (median)
  int runs = 0;
  std::vector<ProfileRow> stages;  // in order of first appearance, nested by depth
  std::vector<ProfileRow> ops;     // top-level operators inside stages, by time
  double gemm_gflop_per_s = 0;     // the GEMM of the profiled precision (the efficiency reference)
};

ProfileReport RunProfile(const ProfileOptions& options);
std::string FormatProfileReport(const ProfileReport& report);

}  // namespace rim::bench
