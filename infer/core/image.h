// Image loading and network preprocessing shared by every command that feeds images to a net.
//
// Convention (DESIGN.md "Images"): RGB, float32 in [0, 1], channels first, then ImageNet
// mean/std normalisation. Resizing matches torchvision's T.Resize on PIL images (SALAD's
// evaluation transform): bilinear with antialiasing when shrinking, align_corners false.
#pragma once

#include <ATen/core/Tensor.h>

#include <string>
#include <vector>

namespace rim {

// ImageNet statistics used by DINOv2, SALAD and DeDoDe.
inline constexpr float kImageNetMean[3] = {0.485f, 0.456f, 0.406f};
inline constexpr float kImageNetStd[3] = {0.229f, 0.224f, 0.225f};

// Reads an image file (any format OpenCV decodes; 8- or 16-bit, grey, BGR or BGRA) as an RGB
// float32 tensor (3, H, W) in [0, 1]. Throws rim::Error naming the file when it is missing or
// cannot be decoded.
at::Tensor ReadImageRgb(const std::string& path);

// Resizes (3, H, W) or (B, 3, H, W) float images to height x width (bilinear, antialiased when
// shrinking, align_corners false). Returns the input unchanged when the size already matches.
at::Tensor ResizeImage(const at::Tensor& image, int64_t height, int64_t width);

// (x - mean) / std per channel for (3, H, W) or (B, 3, H, W) RGB images in [0, 1].
at::Tensor NormalizeImageNet(const at::Tensor& image);

// ReadImageRgb + ResizeImage + NormalizeImageNet: the input of DINOv2 / SALAD, (3, h, w).
at::Tensor LoadNetworkImage(const std::string& path, int64_t height, int64_t width);

// Image files (jpg, jpeg, png, bmp, tif, tiff, webp, ppm, pgm; case-insensitive) directly in
// `dir` (or below it with `recursive`), as paths relative to `dir`, sorted. Throws when `dir`
// is not a directory.
std::vector<std::string> ListImages(const std::string& dir, bool recursive = false);

}  // namespace rim
