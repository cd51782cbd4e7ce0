// `rim bench distill`: a distillation run and benchmark: trains the tiny (or paper) student on a
// database with a random-init teacher, the same TrainDistill as `rim train distill`, and prints
// the validation metrics before / after, throughput, the fp16 token caches' error and the peak
// RSS. A benchmark, never a timed test.
#pragma once

#include <string>

namespace rim::bench {

struct DistillBenchOptions {
  std::string db;           // the training database (required)
  std::string queries;      // optional queries.csv whose images join the training images
  std::string val_queries;  // optional validation queries.csv (pairs against --db)
  std::string out;          // output folder (checkpoints); empty: none
  std::string preset = "tiny";
  int size = 112, epochs = 8, batch = 4, max_steps = 0, max_images = 0;
  double lr = 1e-3;
  bool no_cache = false;    // recompute the frozen backbones every step
  bool fp32_cache = false;  // float32 token caches instead of float16
};

void RunDistillBench(const DistillBenchOptions& b);

}  // namespace rim::bench
