// Losses of the teacher trained on rendered correspondences (the DeDoDe recipe of
// Edstedt et al., "DeDoDe: Detect, Don't Describe", 3DV 2024, which the RIM paper's Section 3.4
// teacher follows).
//
// * Dual-softmax correspondence loss (DeDoDe's descriptor objective). Keypoints are sampled in
//   both images; their descriptors a_i (N, C) and b_j (M, C) are L2-normalised (when `normalize`)
//   and correlated, S = inv_temperature * a b^T. The dual-softmax log-probability of (i, j) is
//       log P_ij = log softmax_i(S_:j)_i + log softmax_j(S_i:)_j
//   (column softmax over A's keypoints plus row softmax over B's), and the loss is the mean over
//   the K ground-truth matches (i_k, j_k) of -log P_{i_k j_k}. DeDoDe trains at inverse
//   temperature 20 on normalised descriptors, the value its matcher uses at inference.
// * Keypoint likelihood loss (DeDoDe's detector objective): the detector's logits (H, W) define
//   an image-wide distribution p = softmax over all pixels; the loss is the mean over target
//   pixels t_k of -log p(t_k). DeDoDe's targets are 3D-consistent keypoints (SfM tracks); ours are
//   detections verified by the ground-truth warp (train/teacher.h).
#pragma once

#include <ATen/core/Tensor.h>

namespace rim::losses {

struct DualSoftmaxLossOptions {
  double inv_temperature = 20.0;  // DeDoDe: 20
  bool normalize = true;          // L2-normalise descriptors first (DeDoDe: true)
  void Check() const;
};

// log P (N, M) of two descriptor sets (N, C), (M, C).
at::Tensor DualLogSoftmax(const at::Tensor& desc_a, const at::Tensor& desc_b,
                          const DualSoftmaxLossOptions& options = {});

// Mean of -log P over the matches (K, 2) int64 (index in A, index in B); K > 0.
at::Tensor DualSoftmaxCorrespondenceLoss(const at::Tensor& desc_a, const at::Tensor& desc_b,
                                         const at::Tensor& matches,
                                         const DualSoftmaxLossOptions& options = {});

// Mean of -log softmax(logits over all H * W pixels) at flat pixel indices `targets` (K,) int64;
// logits (H, W) or (1, H, W) or (1, 1, H, W); K > 0.
at::Tensor KeypointLikelihoodLoss(const at::Tensor& logits, const at::Tensor& targets);

}  // namespace rim::losses
