#include "train/bench/distill_bench.h"

#include <torch/torch.h>

#include <cstdio>
#include <string>
#include <vector>

#include "infer/bench/bench.h"
#include "infer/core/memory.h"
#include "train/distill.h"

namespace rim::bench {

void RunDistillBench(const DistillBenchOptions& b) {
  torch::manual_seed(0);
  rim::nets::VprModel retriever(rim::nets::VprModelConfig::Preset(b.preset));
  retriever->eval();
  rim::train::DistillTeacher teacher = rim::train::MakeDistillTeacher(b.preset, 1);
  rim::nets::RimStudent student = rim::train::MakeDistillStudent(b.preset, retriever, teacher, 2);
  rim::train::DistillOptions o;
  o.height = o.width = b.size;
  o.epochs = b.epochs;
  o.batch = b.batch;
  o.lr = b.lr;
  o.max_steps = b.max_steps;
  o.out_dir = b.out;
  o.cache_tokens = !b.no_cache;
  o.cache_half = !b.fp32_cache;
  o.val_stride = b.size >= 224 ? 8 : 4;
  o.val_agree_px = o.val_stride;
  o.progress = false;
  std::vector<std::string> qs;
  if (!b.queries.empty()) qs.push_back(b.queries);
  auto images = rim::train::DistillTrainingImages({b.db}, qs);
  if (b.max_images > 0 && size_t(b.max_images) < images.size()) images.resize(size_t(b.max_images));
  std::vector<rim::train::DistillPair> pairs;
  if (b.max_steps == 0 || !b.val_queries.empty())
    pairs = rim::train::MakeValidationPairs(b.val_queries, b.db, 2, 16);
  auto r = rim::train::TrainDistill(retriever, student, teacher, images, pairs, o);
  std::printf(
      "rim bench distill %s %dx%d batch %d: %lld steps, %zu images, final loss %.4f, %.2f images/s "
      "(caches %s, fill %.1f s), peak RSS %.0f MiB\n",
      b.preset.c_str(), b.size, b.size, b.batch, static_cast<long long>(r.steps), images.size(),
      r.final_loss, r.images_per_second, b.no_cache ? "off" : (b.fp32_cache ? "fp32" : "fp16"),
      r.cache_seconds, PeakRssBytes() / (1024.0 * 1024.0));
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
}

}  // namespace rim::bench
