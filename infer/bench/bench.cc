#include "infer/bench/bench.h"

#include <torch/torch.h>

#include <algorithm>
#include <chrono>
#include <sstream>

#include "data/core/check.h"
#include "infer/core/device.h"
#include "infer/core/memory.h"
#include "infer/core/precision.h"
#include "infer/nets/salad.h"
#include "infer/nets/vpr_model.h"

#ifdef RIM_TORCH_HAS_CUDA
#include <torch/cuda.h>
#endif

namespace rim::bench {

void BenchOptions::Check() const {
  RIM_CHECK(size > 0 && size % 14 == 0)
      << "bench size must be a positive multiple of 14, got " << size;
  RIM_CHECK(!batches.empty()) << "bench needs at least one batch size";
  for (int b : batches) RIM_CHECK_GT(b, 0) << "batch sizes must be positive";
  RIM_CHECK(warmup >= 0 && runs > 0) << "bench needs runs > 0 and warmup >= 0";
  RIM_CHECK_GT(aggregation_batch, 0) << "aggregation batch must be positive";
}

namespace {

void Sync(const c10::Device& device) {
#ifdef RIM_TORCH_HAS_CUDA
  if (device.is_cuda()) torch::cuda::synchronize(device.index() < 0 ? 0 : device.index());
#else
  (void)device;
#endif
}

template <typename Fn>
std::vector<double> TimeRuns(const c10::Device& device, int warmup, int runs, Fn&& fn) {
  for (int i = 0; i < warmup; ++i) fn();
  Sync(device);
  std::vector<double> ms;
  for (int i = 0; i < runs; ++i) {
    const auto t0 = std::chrono::steady_clock::now();
    fn();
    Sync(device);
    ms.push_back(
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
  }
  return ms;
}

double Median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  const size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

}  // namespace

BenchReport RunBench(const BenchOptions& o) {
  o.Check();
  const c10::Device device = o.device;
  BenchReport report;
  report.device = device.str();
  report.model = o.model;
  torch::manual_seed(0);
  nets::VprModel model(nets::VprModelConfig::Preset(o.model));
  auto vit = model->backbone()->model();
  nets::InitDinoV2Weights(vit);
  model->eval();
  model->to(device);
  for (const auto& p : model->parameters()) report.num_parameters += p.numel();
  report.runtime = RuntimeSummary();

  c10::InferenceMode inference;
  const Precision precision = o.precision;
  report.precision = PrecisionName(precision);
  auto forward = [&](const at::Tensor& x) {
    AutocastGuard autocast(precision, device);
    return model->forward(x).to(torch::kFloat32);
  };
  for (int b : o.batches) {
    at::Tensor x = torch::randn({b, 3, o.size, o.size}, torch::TensorOptions().device(device));
    if (precision != Precision::kFloat32 && report.timings.empty()) {
      const at::Tensor cos = (forward(x) * model->forward(x)).sum(-1);
      report.min_cosine_to_fp32 = cos.min().item<double>();
    }
    std::vector<double> ms = TimeRuns(device, o.warmup, o.runs, [&] { (void)forward(x); });
    BatchTiming t;
    t.batch = b;
    t.median_ms = Median(ms);
    t.min_ms = *std::min_element(ms.begin(), ms.end());
    t.max_ms = *std::max_element(ms.begin(), ms.end());
    t.images_per_s = 1000.0 * b / t.median_ms;
    report.timings.push_back(t);
  }
  report.peak_rss_bytes = PeakRssBytes();

  if (o.compare_aggregation) {
    const auto& c = model->config().aggregator;
    const int64_t side = o.size / model->config().backbone.model.patch_size;
    const int64_t n = side * side;
    auto opts = torch::TensorOptions().device(device);
    at::Tensor f = torch::randn({o.aggregation_batch, c.cluster_dim, n}, opts);
    at::Tensor p = torch::rand({o.aggregation_batch, c.num_clusters, n}, opts);
    at::Tensor a = nets::AggregateMatmul(f, p), r = nets::AggregateMaterialised(f, p);
    report.aggregation_max_abs_diff = (a - r).abs().max().item<double>();
    report.aggregation_matmul_ms =
        Median(TimeRuns(device, o.warmup, o.runs, [&] { (void)nets::AggregateMatmul(f, p); }));
    report.aggregation_materialised_ms = Median(
        TimeRuns(device, o.warmup, o.runs, [&] { (void)nets::AggregateMaterialised(f, p); }));
    report.peak_rss_after_comparison_bytes = PeakRssBytes();
  }
  return report;
}

std::string FormatReport(const BenchReport& r) {
  std::ostringstream os;
  char buf[256];
  os << r.runtime << "\n";
  os << "model " << r.model << " (" << r.num_parameters << " parameters, random weights) on "
     << r.device << ", precision " << r.precision << "\n";
  if (r.precision != "fp32") {
    std::snprintf(buf, sizeof(buf), "lowest descriptor cosine to float32: %.5f\n",
                  r.min_cosine_to_fp32);
    os << buf;
  }
  os << "batch  median_ms     min_ms     max_ms   images/s\n";
  for (const auto& t : r.timings) {
    std::snprintf(buf, sizeof(buf), "%5d %10.1f %10.1f %10.1f %10.2f\n", t.batch, t.median_ms,
                  t.min_ms, t.max_ms, t.images_per_s);
    os << buf;
  }
  std::snprintf(buf, sizeof(buf), "peak RSS %.3f GiB (VmHWM after the model runs)\n",
                r.peak_rss_bytes / double(1 << 30));
  os << buf;
  if (r.aggregation_matmul_ms > 0) {
    std::snprintf(buf, sizeof(buf),
                  "SALAD aggregation: matmul %.2f ms, materialising %.2f ms, ratio %.1fx "
                  "(max |diff| %.2g); peak RSS after it %.3f GiB\n",
                  r.aggregation_matmul_ms, r.aggregation_materialised_ms,
                  r.aggregation_materialised_ms / r.aggregation_matmul_ms,
                  r.aggregation_max_abs_diff, r.peak_rss_after_comparison_bytes / double(1 << 30));
    os << buf;
  }
  return os.str();
}

}  // namespace rim::bench
