// `rim bench train`: one Stage-1 optimiser step (multi-similarity + self-distillation, AdamW,
// the paper's freeze policy) with the frozen backbone's outputs cached versus recomputed every
// step; random weights and images. A benchmark, never a timed test.
#pragma once

#include <c10/core/Device.h>

#include <string>

#include "infer/core/precision.h"

namespace rim::bench {

// Prints the runtime, the cached step's median over `runs`, the recomputed step's over
// max(1, runs / 5) and the peak RSS; with `trace`, a Chrome trace of one more cached step.
void BenchStage1(const std::string& preset, int batch, int size, int runs, c10::Device device,
                 const std::string& trace, Precision precision);

}  // namespace rim::bench
