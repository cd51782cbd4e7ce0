// Distillation run and benchmark outside the `rim` executable (which links every command):
// trains the tiny (or paper) student on a synthetic-world database with a random-init teacher and
// prints validation metrics before/after, throughput and peak RSS. The same TrainDistill as
// `rim train distill`.
//
//   distill_bench --db DB [--queries Q.csv] [--val-queries V.csv] [--out DIR] [--size 112]
//                 [--epochs 8] [--lr 1e-3] [--batch 4] [--max-steps 0] [--no-cache] [--fp32-cache]
//                 [--preset tiny|paper] [--threads 2] [--max-images N]
#include <torch/torch.h>

#include <cstdio>
#include <fstream>
#include <cstdlib>
#include <iostream>
#include <string>

#include "train/distill.h"
#include "data/core/strings.h"

namespace {
// VmHWM of this process in MiB (0 when /proc is not there).
double PeakRssMiB() {
  std::ifstream in("/proc/self/status");
  for (std::string line; std::getline(in, line);) {
    if (rim::StartsWith(line, "VmHWM:")) return std::atof(line.c_str() + 6) / 1024.0;
  }
  return 0;
}
}  // namespace

int main(int argc, char** argv) {
  std::string db, queries, val_queries, out, preset = "tiny";
  int size = 112, epochs = 8, batch = 4, max_steps = 0, threads = 2, max_images = 0;
  double lr = 1e-3;
  bool no_cache = false, fp32_cache = false;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto next = [&]() -> std::string {
      if (i + 1 >= argc) {
        std::fprintf(stderr, "%s needs a value\n", a.c_str());
        std::exit(2);
      }
      return argv[++i];
    };
    if (a == "--db")
      db = next();
    else if (a == "--queries")
      queries = next();
    else if (a == "--val-queries")
      val_queries = next();
    else if (a == "--out")
      out = next();
    else if (a == "--preset")
      preset = next();
    else if (a == "--size")
      size = std::atoi(next().c_str());
    else if (a == "--epochs")
      epochs = std::atoi(next().c_str());
    else if (a == "--batch")
      batch = std::atoi(next().c_str());
    else if (a == "--max-steps")
      max_steps = std::atoi(next().c_str());
    else if (a == "--max-images")
      max_images = std::atoi(next().c_str());
    else if (a == "--threads")
      threads = std::atoi(next().c_str());
    else if (a == "--lr")
      lr = std::atof(next().c_str());
    else if (a == "--no-cache")
      no_cache = true;
    else if (a == "--fp32-cache")
      fp32_cache = true;
    else {
      std::fprintf(stderr, "unknown argument %s\n", a.c_str());
      return 2;
    }
  }
  if (db.empty()) {
    std::fprintf(stderr, "distill_bench needs --db\n");
    return 2;
  }
  try {
    torch::set_num_threads(threads);
    torch::manual_seed(0);
    rim::nets::VprModel retriever(rim::nets::VprModelConfig::Preset(preset));
    retriever->eval();
    rim::train::DistillTeacher teacher = rim::train::MakeDistillTeacher(preset, 1);
    rim::nets::RimStudent student = rim::train::MakeDistillStudent(preset, retriever, teacher, 2);
    rim::train::DistillOptions o;
    o.height = o.width = size;
    o.epochs = epochs;
    o.batch = batch;
    o.lr = lr;
    o.max_steps = max_steps;
    o.out_dir = out;
    o.cache_tokens = !no_cache;
    o.cache_half = !fp32_cache;
    o.val_stride = size >= 224 ? 8 : 4;
    o.val_agree_px = o.val_stride;
    o.progress = false;
    std::vector<std::string> qs;
    if (!queries.empty()) qs.push_back(queries);
    auto images = rim::train::DistillTrainingImages({db}, qs);
    if (max_images > 0 && size_t(max_images) < images.size()) images.resize(size_t(max_images));
    std::vector<rim::train::DistillPair> pairs;
    if (max_steps == 0 || !val_queries.empty())
      pairs = rim::train::MakeValidationPairs(val_queries, db, 2, 16);
    auto r = rim::train::TrainDistill(retriever, student, teacher, images, pairs, o);
    std::printf(
        "distill_bench %s %dx%d batch %d: %lld steps, %zu images, final loss %.4f, %.2f images/s "
        "(caches %s, fill %.1f s), peak RSS %.0f MiB\n",
        preset.c_str(), size, size, batch, static_cast<long long>(r.steps), images.size(),
        r.final_loss, r.images_per_second, no_cache ? "off" : (fp32_cache ? "fp32" : "fp16"),
        r.cache_seconds, PeakRssMiB());
    if (r.half_error.images > 0) {
      std::printf(
          "  fp16 cache: token rel err teacher %.2e student %.2e; map cos (fp16 vs fp32) teacher "
          "mean %.6f "
          "min %.6f, student mean %.6f min %.6f\n",
          r.half_error.teacher_token_rel, r.half_error.student_token_rel,
          r.half_error.teacher_map_cos_mean, r.half_error.teacher_map_cos_min,
          r.half_error.student_map_cos_mean, r.half_error.student_map_cos_min);
    }
    for (const auto& [name, m] : {std::pair{"initial", r.initial},
                                  std::pair{"final", r.final_metrics}, std::pair{"best", r.best}}) {
      if (m.pairs == 0) continue;
      std::printf(
          "  %-7s cosine %.4f agreement %.4f (exact %.4f) inliers student %.1f teacher %.1f "
          "(MNN %.1f / %.1f, %lld pairs)\n",
          name, m.cosine, m.agreement, m.exact_agreement, m.student_inliers, m.teacher_inliers,
          m.student_matches, m.teacher_matches, static_cast<long long>(m.pairs));
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "distill_bench: %s\n", e.what());
    return 1;
  }
  return 0;
}
