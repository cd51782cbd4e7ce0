// `rim bench match`: the local branch on random inputs, on the CPU with rim's --threads: the
// dual-softmax matcher (fused vs the reference formulation, identical matches checked; without
// the SIMD kernels; the chunked torch-op path), mutual NN and, with `nets`, the DeDoDe detector L /
// descriptor B / VGG19-BN stream / RIM student decoder at paper widths. A benchmark, never a timed
// test.
#pragma once

namespace rim::bench {

struct MatchBenchOptions {
  int size = 322;        // square image side of the network timings (multiple of 14)
  int keypoints = 2000;  // keypoints on each side (half of B are noisy copies of A's)
  int repeats = 5;       // timed runs after one warm-up (median reported)
  bool nets = false;     // also time the networks
};

// Prints one line per timing to stdout.
void RunMatchBench(const MatchBenchOptions& opt);

}  // namespace rim::bench
