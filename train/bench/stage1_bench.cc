#include "train/bench/stage1_bench.h"

#include <torch/csrc/autograd/profiler_legacy.h>
#include <torch/torch.h>

#include <algorithm>
#include <chrono>
#include <iostream>
#include <vector>

#include "infer/bench/bench.h"
#include "infer/core/device.h"
#include "infer/core/memory.h"
#include "infer/nets/vpr_model.h"
#include "losses/metric_losses.h"
#include "train/retriever.h"

namespace rim::bench {

// Times one Stage-1 optimiser step (multi-similarity + self-distillation, AdamW, paper freeze
// policy) with the frozen backbone's outputs cached versus recomputed every step.
void BenchStage1(const std::string& preset, int batch, int size, int runs, c10::Device device,
                 const std::string& trace, Precision precision) {
  torch::manual_seed(0);
  nets::VprModel model(nets::VprModelConfig::Preset(preset));
  nets::VprModel reference(nets::VprModelConfig::Preset(preset));
  model->to(device);
  reference->to(device);
  reference->eval();
  train::ApplyFreezePolicy(model, train::FreezePolicy{});
  std::vector<at::Tensor> params;
  for (auto& p : model->parameters()) {
    if (p.requires_grad()) params.push_back(p);
  }
  torch::optim::AdamW opt(params, torch::optim::AdamWOptions(6e-5).weight_decay(9.5e-9));
  at::Tensor images = torch::randn({batch, 3, size, size}, torch::TensorOptions().device(device));
  std::vector<int64_t> lab;
  for (int i = 0; i < batch; ++i) lab.push_back(i / 4);
  at::Tensor labels = torch::tensor(lab, torch::kLong).to(device);
  nets::BackboneOutput cached;
  {
    torch::NoGradGuard ng;
    cached = model->backbone()->forward(images);
  }
  model->train();
  // As in training: with the token cache the reference descriptors are computed once per image;
  // without it one backbone pass per step feeds both aggregators.
  at::Tensor cached_v0;
  {
    torch::NoGradGuard ng;
    cached_v0 = reference->aggregator()->forward(cached.features, cached.token);
  }
  auto step = [&](bool use_cache) {
    auto t0 = std::chrono::steady_clock::now();
    opt.zero_grad();
    at::Tensor v, v0;
    AutocastGuard autocast(precision, device);
    if (use_cache) {
      v = model->aggregator()->forward(cached.features, cached.token);
      v0 = cached_v0;
    } else {
      nets::BackboneOutput b;
      {
        torch::NoGradGuard ng;
        b = model->backbone()->forward(images);
        v0 = reference->aggregator()->forward(b.features, b.token);
      }
      v = model->aggregator()->forward(b.features, b.token);
    }
    v = v.to(torch::kFloat32);
    at::Tensor loss = losses::MultiSimilarityLossWithMiner(v, labels) +
                      losses::DescriptorSelfDistillation(v, v0, 0.5);
    loss.backward();
    opt.step();
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  };
  auto median = [&](bool use_cache, int n) {
    step(use_cache);  // warm-up
    std::vector<double> t;
    for (int i = 0; i < n; ++i) t.push_back(step(use_cache));
    std::sort(t.begin(), t.end());
    return t[t.size() / 2];
  };
  std::cout << RuntimeSummary() << "\n";
  const double cached_s = median(true, runs);
  std::cout << "stage1 step, " << preset << ", batch " << batch << " at " << size << "x" << size
            << ", " << PrecisionName(precision) << ": cached tokens " << 1000 * cached_s
            << " ms (median of " << runs << ")" << std::endl;
  if (!trace.empty()) {
    // One more cached step under the autograd profiler (chrome://tracing / Perfetto format).
    {
      torch::autograd::profiler::RecordProfile guard(trace);
      step(true);
    }
    std::cout << "trace of one cached step: " << trace << std::endl;
  }
  const double full_s = median(false, std::max(1, runs / 5));
  std::cout << "stage1 step, backbone recomputed: " << 1000 * full_s << " ms; speed-up "
            << full_s / cached_s << "x; peak RSS " << PeakRssBytes() / (1024.0 * 1024.0)
            << " MiB\n";
}

}  // namespace rim::bench
