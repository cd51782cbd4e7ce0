// Benchmark of the local branch on random inputs (CPU unless --device): the dual-softmax matcher
// (fused vs the reference formulation, identical matches checked), mutual NN, and the DeDoDe
// detector L / descriptor B / VGG19-BN stream / RIM student decoder at paper widths.
//
//   local_bench [--threads 2] [--size 322] [--keypoints 2000] [--repeats 5] [--nets]
#include <torch/torch.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <functional>
#include <string>

#include "infer/match/dual_softmax_kernels.h"
#include "infer/match/matchers.h"
#include "infer/nets/dedode.h"
#include "infer/nets/rim_student.h"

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

int main(int argc, char** argv) {
  int threads = 2, size = 322, keypoints = 2000, repeats = 5;
  bool nets = false;
  for (int i = 1; i < argc; ++i) {
    std::string a = argv[i];
    auto next = [&]() { return std::atoi(argv[++i]); };
    if (a == "--threads")
      threads = next();
    else if (a == "--size")
      size = next();
    else if (a == "--keypoints")
      keypoints = next();
    else if (a == "--repeats")
      repeats = next();
    else if (a == "--nets")
      nets = true;
  }
  torch::set_num_threads(threads);
  torch::manual_seed(0);
  torch::NoGradGuard no_grad;
  std::printf("threads %d, %d x %d keypoints, 256-d\n", threads, keypoints, keypoints);

  // Planted matches: half of B are noisy copies of A's rows.
  at::Tensor a = torch::randn({1, keypoints, 256});
  at::Tensor b = torch::randn({1, keypoints, 256});
  b.slice(1, 0, keypoints / 2)
      .copy_(a.slice(1, 0, keypoints / 2) + 0.5 * torch::randn({1, keypoints / 2, 256}));
  rim::match::DualSoftmaxOptions o;  // normalise, 20, 0.01
  rim::match::Matches ref, fused;
  double t_ref = MedianMs(repeats, [&] {
    ref =
        rim::match::SelectMutualMaxima(rim::match::DualSoftmaxProbabilities(a, b, o), o.threshold);
  });
  double t_fused = MedianMs(repeats, [&] { fused = rim::match::DualSoftmaxMatch(a, b, o); });
  const auto* kernels = rim::match::detail::SelectDualSoftmaxKernels();
  // The path of CPUs without AVX2: the kernels switched off.
  const auto previous = rim::match::detail::OverrideDualSoftmaxKernels({true, nullptr});
  rim::match::Matches scalar;
  double t_scalar = MedianMs(repeats, [&] { scalar = rim::match::DualSoftmaxMatch(a, b, o); });
  rim::match::detail::OverrideDualSoftmaxKernels(previous);
  std::printf(
      "dual-softmax without SIMD kernels (torch logsumexp + scalar sweep) %.2f ms, "
      "identical %s; kernels: %s\n",
      t_scalar, torch::equal(scalar.indices, ref.indices) ? "yes" : "NO",
      kernels ? kernels->isa : "none");
  rim::match::DualSoftmaxOptions oc = o;
  oc.force_chunked = true;
  rim::match::Matches chunked;
  double t_chunked = MedianMs(repeats, [&] { chunked = rim::match::DualSoftmaxMatch(a, b, oc); });
  std::printf("dual-softmax chunked torch-op path (CUDA's) %.2f ms, identical %s\n", t_chunked,
              torch::equal(chunked.indices, ref.indices) ? "yes" : "NO");
  double t_mnn = MedianMs(repeats, [&] { rim::match::MutualNearestNeighbours(a, b); });
  double t_mm = MedianMs(repeats, [&] { at::matmul(a, b.transpose(1, 2)); });
  std::printf(
      "dual-softmax reference %.2f ms, fused %.2f ms (%.2fx), matches %ld / %ld, identical %s\n",
      t_ref, t_fused, t_ref / t_fused, (long)fused.size(), (long)ref.size(),
      torch::equal(fused.indices, ref.indices) ? "yes" : "NO");
  std::printf("mutual NN %.2f ms; the correlation matmul alone %.2f ms\n", t_mnn, t_mm);

  if (nets) {
    at::Tensor image = torch::randn({1, 3, size, size});
    rim::nets::DedodeDetector det;
    det->eval();
    rim::nets::DedodeDescriptor desc(rim::nets::DedodeDescriptorBOptions());
    desc->eval();
    rim::nets::RimStudent student;
    student->eval();
    at::Tensor tokens = torch::randn({1, 768, size / 14, size / 14});
    std::vector<at::Tensor> vgg_feats = student->vgg()->forward(image);
    double t_vgg = MedianMs(repeats, [&] { det->encoder()->forward(image); });
    double t_det = MedianMs(repeats, [&] { det->Detect(image, keypoints); });
    double t_desc = MedianMs(repeats, [&] { desc->forward(image); });
    double t_stu = MedianMs(repeats, [&] { student->Decode(vgg_feats, tokens); });
    det->encoder()->FoldBatchNorm();
    double t_det_fold = MedianMs(repeats, [&] { det->Detect(image, keypoints); });
    std::printf(
        "%dx%d: VGG19-BN stream %.1f ms, detector L (%d kps) %.1f ms (BN folded %.1f ms), "
        "descriptor B %.1f ms, student decoder %.1f ms\n",
        size, size, t_vgg, keypoints, t_det, t_det_fold, t_desc, t_stu);
  }
  return 0;
}
