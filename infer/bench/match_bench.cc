#include "infer/bench/match_bench.h"

#include <torch/torch.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <functional>
#include <string>
#include <vector>

#include "data/core/check.h"
#include "infer/match/dual_softmax_kernels.h"
#include "infer/match/matchers.h"
#include "infer/nets/dedode.h"
#include "infer/nets/rim_student.h"

namespace rim::bench {
namespace {

double MedianMs(int repeats, const std::function<void()>& fn) {
  fn();  // warm-up
  std::vector<double> ms;
  for (int r = 0; r < repeats; ++r) {
    auto t0 = std::chrono::steady_clock::now();
    fn();
    ms.push_back(
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
  }
  std::sort(ms.begin(), ms.end());
  return ms[ms.size() / 2];
}

}  // namespace

void RunMatchBench(const MatchBenchOptions& opt) {
  RIM_CHECK_GE(opt.keypoints, 2) << "rim bench match: --keypoints";
  RIM_CHECK_GE(opt.repeats, 1) << "rim bench match: --repeats";
  RIM_CHECK(!opt.nets || (opt.size >= 14 && opt.size % 14 == 0))
      << "rim bench match: --size must be a positive multiple of 14, got " << opt.size;
  torch::manual_seed(0);
  torch::NoGradGuard no_grad;
  std::printf("threads %d, %d x %d keypoints, 256-d\n", torch::get_num_threads(), opt.keypoints,
              opt.keypoints);

  // Planted matches: half of B are noisy copies of A's rows.
  at::Tensor a = torch::randn({1, opt.keypoints, 256});
  at::Tensor b = torch::randn({1, opt.keypoints, 256});
  b.slice(1, 0, opt.keypoints / 2)
      .copy_(a.slice(1, 0, opt.keypoints / 2) + 0.5 * torch::randn({1, opt.keypoints / 2, 256}));
  rim::match::DualSoftmaxOptions o;  // normalise, 20, 0.01
  rim::match::Matches ref, fused;
  double t_ref = MedianMs(opt.repeats, [&] {
    ref =
        rim::match::SelectMutualMaxima(rim::match::DualSoftmaxProbabilities(a, b, o), o.threshold);
  });
  double t_fused = MedianMs(opt.repeats, [&] { fused = rim::match::DualSoftmaxMatch(a, b, o); });
  const auto* kernels = rim::match::detail::SelectDualSoftmaxKernels();
  // The path of CPUs without AVX2: the kernels switched off.
  const auto previous = rim::match::detail::OverrideDualSoftmaxKernels({true, nullptr});
  rim::match::Matches scalar;
  double t_scalar = MedianMs(opt.repeats, [&] { scalar = rim::match::DualSoftmaxMatch(a, b, o); });
  rim::match::detail::OverrideDualSoftmaxKernels(previous);
  std::printf(
      "dual-softmax without SIMD kernels (torch logsumexp + scalar sweep) %.2f ms, "
      "identical %s; kernels: %s\n",
      t_scalar, torch::equal(scalar.indices, ref.indices) ? "yes" : "NO",
      kernels ? kernels->isa : "none");
  rim::match::DualSoftmaxOptions oc = o;
  oc.force_chunked = true;
  rim::match::Matches chunked;
  double t_chunked =
      MedianMs(opt.repeats, [&] { chunked = rim::match::DualSoftmaxMatch(a, b, oc); });
  std::printf("dual-softmax chunked torch-op path (CUDA's) %.2f ms, identical %s\n", t_chunked,
              torch::equal(chunked.indices, ref.indices) ? "yes" : "NO");
  double t_mnn = MedianMs(opt.repeats, [&] { rim::match::MutualNearestNeighbours(a, b); });
  double t_mm = MedianMs(opt.repeats, [&] { at::matmul(a, b.transpose(1, 2)); });
  std::printf(
      "dual-softmax reference %.2f ms, fused %.2f ms (%.2fx), matches %ld / %ld, identical %s\n",
      t_ref, t_fused, t_ref / t_fused, (long)fused.size(), (long)ref.size(),
      torch::equal(fused.indices, ref.indices) ? "yes" : "NO");
  std::printf("mutual NN %.2f ms; the correlation matmul alone %.2f ms\n", t_mnn, t_mm);

  if (opt.nets) {
    at::Tensor image = torch::randn({1, 3, opt.size, opt.size});
    rim::nets::DedodeDetector det;
    det->eval();
    rim::nets::DedodeDescriptor desc(rim::nets::DedodeDescriptorBOptions());
    desc->eval();
    rim::nets::RimStudent student;
    student->eval();
    // As the deployment paths run them.
    rim::nets::UseInferenceLayout(*det);
    rim::nets::UseInferenceLayout(*desc);
    rim::nets::UseInferenceLayout(*student);
    at::Tensor tokens = torch::randn({1, 768, opt.size / 14, opt.size / 14});
    std::vector<at::Tensor> vgg_feats = student->vgg()->forward(image);
    double t_vgg = MedianMs(opt.repeats, [&] { det->encoder()->forward(image); });
    double t_det = MedianMs(opt.repeats, [&] { det->Detect(image, opt.keypoints); });
    double t_desc = MedianMs(opt.repeats, [&] { desc->forward(image); });
    double t_stu = MedianMs(opt.repeats, [&] { student->Decode(vgg_feats, tokens); });
    det->encoder()->FoldBatchNorm();
    double t_det_fold = MedianMs(opt.repeats, [&] { det->Detect(image, opt.keypoints); });
    std::printf(
        "%dx%d: VGG19-BN stream %.1f ms, detector L (%d kps) %.1f ms (BN folded %.1f ms), "
        "descriptor B %.1f ms, student decoder %.1f ms\n",
        opt.size, opt.size, t_vgg, opt.keypoints, t_det, t_det_fold, t_desc, t_stu);
  }
}

}  // namespace rim::bench
