#include "infer/nets/keypoints.h"

#include <torch/torch.h>

#include "data/core/check.h"

namespace rim::nets {
namespace {

at::Tensor SizeOf(const at::Tensor& like, int64_t width, int64_t height) {
  RIM_CHECK(like.dim() >= 1 && like.size(-1) == 2)
      << "keypoints must be (..., 2), got " << like.sizes();
  RIM_CHECK(width > 0 && height > 0)
      << "image size must be positive, got " << width << "x" << height;
  return torch::tensor({double(width), double(height)}, like.options());
}

double Shift(PixelConvention convention) {
  return convention == PixelConvention::kOpenCv ? 0.5 : 0.0;
}

}  // namespace

at::Tensor NormalizedToPixel(const at::Tensor& keypoints, int64_t width, int64_t height,
                             PixelConvention convention) {
  const at::Tensor size = SizeOf(keypoints, width, height);
  return (keypoints + 1) * size / 2 - Shift(convention);
}

at::Tensor PixelToNormalized(const at::Tensor& pixels, int64_t width, int64_t height,
                             PixelConvention convention) {
  const at::Tensor size = SizeOf(pixels, width, height);
  return (pixels + Shift(convention)) * 2 / size - 1;
}

}  // namespace rim::nets
