#include "infer/core/image.h"

#include <torch/torch.h>

#include <algorithm>
#include <cctype>
#include <filesystem>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <set>

#include "data/core/check.h"
#include "data/core/fs.h"
#include "data/core/image_file.h"

namespace rim {

namespace fs = std::filesystem;
namespace F = torch::nn::functional;

at::Tensor ReadImageRgb(const std::string& path) {
  RIM_CHECK(fs::is_regular_file(path)) << "image " << path << " does not exist";
  // Truncated JPEG/PNG files and absurd sizes are refused before decoding (data/core/image_file.h).
  std::string bytes = ReadFileToString(path);
  ProbeImageBytes(bytes, path);
  cv::Mat raw = cv::imdecode(cv::Mat(1, static_cast<int>(bytes.size()), CV_8U, bytes.data()),
                             cv::IMREAD_UNCHANGED);
  RIM_CHECK(!raw.empty()) << "cannot decode image " << path << " (unsupported or corrupt file)";
  RIM_CHECK(raw.depth() == CV_8U || raw.depth() == CV_16U)
      << "image " << path << " has an unsupported pixel depth (expected 8 or 16 bit)";
  const double scale = raw.depth() == CV_8U ? 1.0 / 255.0 : 1.0 / 65535.0;
  cv::Mat rgb;
  switch (raw.channels()) {
    case 1:
      cv::cvtColor(raw, rgb, cv::COLOR_GRAY2RGB);
      break;
    case 3:
      cv::cvtColor(raw, rgb, cv::COLOR_BGR2RGB);
      break;
    case 4:
      cv::cvtColor(raw, rgb, cv::COLOR_BGRA2RGB);
      break;
    default:
      RIM_FAIL() << "image " << path << " has " << raw.channels() << " channels";
  }
  cv::Mat f;
  rgb.convertTo(f, CV_32FC3, scale);
  at::Tensor hwc = torch::from_blob(f.data, {f.rows, f.cols, 3}, torch::kFloat32);
  return hwc.permute({2, 0, 1}).contiguous();  // copies out of the cv::Mat
}

at::Tensor ResizeImage(const at::Tensor& image, int64_t height, int64_t width) {
  RIM_CHECK(image.dim() == 3 || image.dim() == 4)
      << "ResizeImage expects (3, H, W) or (B, 3, H, W), got " << image.sizes();
  RIM_CHECK(height > 0 && width > 0)
      << "resize target must be positive, got " << height << "x" << width;
  const int64_t h = image.size(-2), w = image.size(-1);
  if (h == height && w == width) return image;
  at::Tensor batch = image.dim() == 3 ? image.unsqueeze(0) : image;
  const bool shrink = height < h || width < w;
  at::Tensor out =
      F::interpolate(batch.to(torch::kFloat32), F::InterpolateFuncOptions()
                                                    .size(std::vector<int64_t>{height, width})
                                                    .mode(torch::kBilinear)
                                                    .align_corners(false)
                                                    .antialias(shrink));
  return image.dim() == 3 ? out.squeeze(0) : out;
}

at::Tensor NormalizeImageNet(const at::Tensor& image) {
  RIM_CHECK((image.dim() == 3 && image.size(0) == 3) || (image.dim() == 4 && image.size(1) == 3))
      << "NormalizeImageNet expects RGB (3, H, W) or (B, 3, H, W), got " << image.sizes();
  auto opts = image.options().dtype(torch::kFloat32);
  at::Tensor mean = torch::tensor({kImageNetMean[0], kImageNetMean[1], kImageNetMean[2]}, opts);
  at::Tensor std = torch::tensor({kImageNetStd[0], kImageNetStd[1], kImageNetStd[2]}, opts);
  mean = mean.view({3, 1, 1});
  std = std.view({3, 1, 1});
  return (image.to(torch::kFloat32) - mean) / std;
}

at::Tensor LoadNetworkImage(const std::string& path, int64_t height, int64_t width) {
  return NormalizeImageNet(ResizeImage(ReadImageRgb(path), height, width));
}

std::vector<std::string> ListImages(const std::string& dir, bool recursive) {
  RIM_CHECK(fs::is_directory(dir)) << "image folder " << dir << " is not a directory";
  static const std::set<std::string> kExt = {".jpg",  ".jpeg", ".png", ".bmp", ".tif",
                                             ".tiff", ".webp", ".ppm", ".pgm"};
  std::vector<std::string> names;
  auto consider = [&](const fs::directory_entry& e) {
    if (!e.is_regular_file()) return;
    std::string ext = e.path().extension().string();
    std::transform(ext.begin(), ext.end(), ext.begin(),
                   [](unsigned char ch) { return std::tolower(ch); });
    if (kExt.count(ext)) names.push_back(fs::relative(e.path(), dir).generic_string());
  };
  if (recursive) {
    for (const auto& e : fs::recursive_directory_iterator(dir)) consider(e);
  } else {
    for (const auto& e : fs::directory_iterator(dir)) consider(e);
  }
  std::sort(names.begin(), names.end());
  return names;
}

}  // namespace rim
