// Local-descriptor distillation loss of the RIM student decoder (RIM paper, Section 3.4, Eq. (9)):
//
//   L = 1/(HW) sum_{u,v} w(u,v) [ l_mse ||S~ - T~||_2^2 + l_cos (1 - cos(S~, T~))
//                                  + l_sgn sum_c ReLU(-S~_c T~_c) ]_{u,v}
//
// on dense maps S = D_S (student) and T = D_T (teacher), (B, C, H, W), made "channel-normalised"
// by L2-normalising each pixel's C-vector: X~ = X / max(||X||_2, eps) (eps = 1e-8; F.normalize).
// Per pixel, with s = S~(u,v), t = T~(u,v):
//   mse(u,v) = sum_c (s_c - t_c)^2   — the squared L2 norm of Eq. (9), summed (not averaged) over
//                                      channels; for unit vectors it equals 2 (1 - cos)
//   cos(u,v) = 1 - <s, t> / (||s|| ||t||)   (= 1 - <s, t> for non-zero pixels)
//   sgn(u,v) = sum_c ReLU(-s_c t_c)  — the channel-wise sign-consistency penalty, summed over
//                                      channels (in [0, 1] for unit vectors)
//   l(u,v)   = l_mse mse + l_cos cos + l_sgn sgn          (paper: l = (1.0, 0.5, 0.1))
//
// Spatial weight w (hard-pixel up-weighting), defined per image b:
//   H_b  = the k = ceil(hard_fraction * H * W) pixels with the largest DETACHED l(u,v) of image b
//          (paper: hard_fraction = 0.2); ties at the threshold are broken by torch.topk;
//   r(u,v) = hard_weight for (u,v) in H_b, 1 otherwise (hard_weight >= 1, default 2);
//   w(u,v) = r(u,v) / mean_{u,v} r    so that the weights of every image average exactly 1:
//          w_hard = hard_weight / (1 + f (hard_weight - 1)), w_easy = 1 / (1 + f (hard_weight - 1))
//          with f = k / (HW) (for f = 0.2, hard_weight = 2: 1.6667 and 0.8333).
// w carries no gradient; hard_fraction = 0 or hard_weight = 1 gives w = 1 everywhere.
// The loss is the mean over the batch of each image's 1/(HW) sum w l.
#pragma once

#include <ATen/core/Tensor.h>

namespace rim::losses {

struct LocalDistillOptions {
  double lambda_mse = 1.0;     // weight of the squared L2 distance (paper: 1.0)
  double lambda_cos = 0.5;     // weight of the cosine dissimilarity (paper: 0.5)
  double lambda_sgn = 0.1;     // weight of the sign-consistency penalty (paper: 0.1)
  double hard_fraction = 0.2;  // fraction of pixels up-weighted per image (paper: 20 %), [0, 1]
  double hard_weight = 2.0;    // raw weight of a hard pixel relative to the others, >= 1
  void Check() const;
};

// The per-pixel terms and the weight, each (B, H, W) (for tests, logs and diagnostics).
struct LocalDistillTerms {
  at::Tensor mse, cos, sgn;  // the three terms of Eq. (9), unweighted
  at::Tensor pixel_loss;     // l = lambda-weighted sum
  at::Tensor weight;         // w (no gradient), mean 1 per image
  at::Tensor loss;           // scalar: mean over the batch of mean_{u,v}(w * l)
};

// Channel-wise L2 normalisation of (B, C, H, W) maps (eps 1e-8).
at::Tensor ChannelNormalize(const at::Tensor& map);

// The hard-pixel weight w of a per-pixel loss (B, H, W) (detached inside), see above.
at::Tensor HardPixelWeights(const at::Tensor& pixel_loss, double hard_fraction, double hard_weight);

// Eq. (9) for student and teacher maps of the same shape (B, C, H, W); the teacher is detached.
LocalDistillTerms LocalDistillationTerms(const at::Tensor& student, const at::Tensor& teacher,
                                         const LocalDistillOptions& options = {});
at::Tensor LocalDistillationLoss(const at::Tensor& student, const at::Tensor& teacher,
                                 const LocalDistillOptions& options = {});

}  // namespace rim::losses
