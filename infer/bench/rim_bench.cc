#include "infer/bench/rim_bench.h"

#include <torch/torch.h>

#include <algorithm>
#include <chrono>
#include <fmt/format.h>
#include <map>

#include "data/core/check.h"
#include "infer/bench/bench.h"
#include "infer/core/device.h"
#include "infer/core/memory.h"
#include "infer/core/precision.h"
#include "infer/match/matchers.h"
#include "infer/nets/rim_model.h"

#ifdef RIM_TORCH_HAS_CUDA
#include <torch/cuda.h>
#endif

namespace rim::bench {
namespace {

void Sync(const c10::Device& device) {
#ifdef RIM_TORCH_HAS_CUDA
  if (device.is_cuda()) torch::cuda::synchronize(device.index() < 0 ? 0 : device.index());
#else
  (void)device;
#endif
}

template <typename Fn>
RimBenchItem Measure(int size, const std::string& name, const RimBenchOptions& o,
                     const c10::Device& device, Fn&& fn) {
  RimBenchItem item;
  item.size = size;
  item.name = name;
  const bool reset = ResetPeakRss();
  for (int i = 0; i < o.warmup; ++i) fn();
  Sync(device);
  std::vector<double> ms;
  for (int i = 0; i < o.runs; ++i) {
    const auto t0 = std::chrono::steady_clock::now();
    fn();
    Sync(device);
    ms.push_back(
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
  }
  std::sort(ms.begin(), ms.end());
  const size_t n = ms.size();
  item.median_ms = n % 2 ? ms[n / 2] : 0.5 * (ms[n / 2 - 1] + ms[n / 2]);
  item.peak_rss_bytes = reset ? PeakRssBytes() : -1;
  return item;
}

}  // namespace

void RimBenchOptions::Check() const {
  RIM_CHECK(!sizes.empty()) << "bench needs at least one size";
  for (int s : sizes) {
    RIM_CHECK(s > 0 && s % 14 == 0) << "bench sizes must be positive multiples of 14, got " << s;
    RIM_CHECK(num_keypoints > 0 && num_keypoints <= int64_t(s) * s)
        << "num_keypoints must lie in 1.." << int64_t(s) * s;
  }
  RIM_CHECK(warmup >= 0 && runs > 0) << "bench needs runs > 0 and warmup >= 0";
}

RimBenchReport RunRimBench(const RimBenchOptions& o) {
  o.Check();
  const c10::Device device = o.device;
  RimBenchReport report;
  report.runtime = RuntimeSummary() + ", precision " + PrecisionName(o.precision);
  c10::InferenceMode guard;
  AutocastGuard autocast(o.precision, device);

  // The RIM model (random weights, paper shapes) and, for the separate pipeline, DeDoDe-G with
  // its own DINOv2-L/14; the SALAD of the separate pipeline is the RIM model's retriever (same
  // weights, same cost).
  nets::RimModelSources sources;
  sources.preset = "paper";
  nets::RimModel model = nets::BuildRimModel(sources);
  if (o.fold_batch_norm) {
    model->student()->vgg()->FoldBatchNorm();
    model->detector()->encoder()->FoldBatchNorm();
  }
  model->to(device);
  nets::DedodeDescriptor teacher{nullptr};
  if (o.teacher) {
    teacher = nets::DedodeDescriptor(nets::DedodeDescriptorGOptions());
    nets::DinoVisionTransformer vit(nets::DinoV2Config::ViTL14());
    nets::InitDinoV2Weights(vit);
    vit->eval();
    vit->to(device);
    nets::AttachDinov2(teacher, vit);
    teacher->eval();
    nets::UseInferenceLayout(*teacher);
    if (o.fold_batch_norm) teacher->vgg()->FoldBatchNorm();
    teacher->to(device);
  }
  const int64_t n = o.num_keypoints;
  for (int size : o.sizes) {
    torch::manual_seed(size);
    const at::Tensor x = torch::randn({1, 3, size, size}).to(device);
    const nets::BackboneOutput tokens = model->retriever()->backbone()->forward(x);
    const std::vector<at::Tensor> vgg = model->student()->vgg()->forward(x);
    const nets::Detections det = model->detector()->Detect(x, n);
    auto& items = report.items;
    items.push_back(Measure(size, "detector L (forward + top-k)", o, device,
                            [&] { model->detector()->Detect(x, n); }));
    items.push_back(Measure(size, "student VGG19-BN stream", o, device,
                            [&] { model->student()->vgg()->forward(x); }));
    items.push_back(Measure(size, "student decoder (given VGG + tokens)", o, device,
                            [&] { model->student()->Decode(vgg, tokens.features); }));
    items.push_back(Measure(size, "SALAD retriever (DINOv2-B + SALAD)", o, device,
                            [&] { model->retriever()->forward(x); }));
    if (o.teacher) {
      items.push_back(
          Measure(size, "DeDoDe-G teacher (dense)", o, device, [&] { teacher->forward(x); }));
    }
    const at::Tensor desc =
        torch::nn::functional::normalize(torch::randn({1, n, 256}).to(device),
                                         torch::nn::functional::NormalizeFuncOptions().dim(-1));
    const at::Tensor desc_b =
        torch::nn::functional::normalize(desc + 0.1 * torch::randn_like(desc),
                                         torch::nn::functional::NormalizeFuncOptions().dim(-1));
    items.push_back(Measure(size, fmt::format("dual-softmax matcher {} x {}", n, n), o, device,
                            [&] { match::DualSoftmaxMatch(desc, desc_b); }));
    items.push_back(Measure(size, "RimModel (global + dense + keypoints + descriptors)", o, device,
                            [&] { model->forward(x, n, true); }));
    if (o.teacher) {
      items.push_back(Measure(size, "separate: SALAD + detector L + descriptor G", o, device, [&] {
        model->retriever()->forward(x);
        nets::Detections d = model->detector()->Detect(x, n);
        nets::SampleDescriptors(teacher->forward(x), d.keypoints);
      }));
    }
    (void)det;
  }
  return report;
}

std::string FormatRimBenchReport(const RimBenchReport& r) {
  std::string s = "runtime: " + r.runtime + "\n";
  s += fmt::format("{:>5}  {:<54} {:>11} {:>13}\n", "size", "item", "median ms", "peak RSS MiB");
  std::map<int, std::pair<double, double>> ratio;  // size -> (rim, separate)
  for (const auto& it : r.items) {
    s += fmt::format("{:>5}  {:<54} {:>11.1f} {:>13}\n", it.size, it.name, it.median_ms,
                     it.peak_rss_bytes < 0
                         ? std::string("n/a")
                         : fmt::format("{:.0f}", double(it.peak_rss_bytes) / (1 << 20)));
    if (it.name.rfind("RimModel", 0) == 0) ratio[it.size].first = it.median_ms;
    if (it.name.rfind("separate", 0) == 0) ratio[it.size].second = it.median_ms;
  }
  for (const auto& [size, p] : ratio) {
    if (p.first > 0 && p.second > 0) {
      s += fmt::format("{}x{}: separate / RimModel = {:.2f}x\n", size, size, p.second / p.first);
    }
  }
  return s;
}

}  // namespace rim::bench
