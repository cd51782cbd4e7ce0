// The one place where keypoints change frame. Inside the nets keypoints are normalised (x, y) in
// [-1, 1] with pixel centres at (i + 0.5) (DESIGN.md; DeDoDe's x_n = (2 i + 1) / W - 1). Pixel
// coordinates come in two conventions, and the caller names the one it means:
//
//   kOpenCv   pixel i's centre at i (cv::KeyPoint, cv::circle, cv::remap):
//             u = (x_n + 1) W / 2 - 0.5
//   kCamera   pixel i's centre at i + 0.5 (data/geo/camera.h: principal point W / 2, the
//             renderer's rays, PnP with our intrinsics): u = (x_n + 1) W / 2
//
// W x H is the size of the image the pixel coordinates refer to. Because the normalised frame
// spans the image's extent [0, W] x [0, H], keypoints found on a resized network input convert
// straight to the original image by passing the original size (cv::resize keeps the extent).
#pragma once

#include <ATen/core/Tensor.h>

#include <cstdint>

namespace rim::nets {

enum class PixelConvention { kOpenCv, kCamera };

// (..., 2) normalised (x, y) -> (..., 2) pixel (u, v) of a width x height image.
at::Tensor NormalizedToPixel(const at::Tensor& keypoints, int64_t width, int64_t height,
                             PixelConvention convention = PixelConvention::kOpenCv);
// (..., 2) pixel (u, v) -> (..., 2) normalised (x, y).
at::Tensor PixelToNormalized(const at::Tensor& pixels, int64_t width, int64_t height,
                             PixelConvention convention = PixelConvention::kOpenCv);

}  // namespace rim::nets
