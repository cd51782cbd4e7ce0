#include <gtest/gtest.h>
#include <torch/torch.h>

#include <filesystem>
#include <fstream>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include "data/core/check.h"
#include "infer/core/image.h"
#include "tests/test_util.h"

namespace rim {
namespace {

TEST(Image, ReadsRgbInUnitRange) {
  const std::string dir = test::MakeTempDir("image");
  cv::Mat bgr(2, 3, CV_8UC3, cv::Scalar(0, 0, 0));
  bgr.at<cv::Vec3b>(0, 0) = cv::Vec3b(255, 0, 0);  // blue
  bgr.at<cv::Vec3b>(1, 2) = cv::Vec3b(0, 0, 255);  // red
  bgr.at<cv::Vec3b>(0, 1) = cv::Vec3b(51, 102, 204);
  const std::string path = dir + "/a.png";
  ASSERT_TRUE(cv::imwrite(path, bgr));
  at::Tensor rgb = ReadImageRgb(path);
  ASSERT_EQ(rgb.sizes(), (std::vector<int64_t>{3, 2, 3}));
  EXPECT_FLOAT_EQ(rgb[2][0][0].item<float>(), 1.0f);  // blue channel of the blue pixel
  EXPECT_FLOAT_EQ(rgb[0][0][0].item<float>(), 0.0f);
  EXPECT_FLOAT_EQ(rgb[0][1][2].item<float>(), 1.0f);  // red channel of the red pixel
  EXPECT_NEAR(rgb[0][0][1].item<float>(), 0.8f, 1e-6);
  EXPECT_NEAR(rgb[1][0][1].item<float>(), 0.4f, 1e-6);
  EXPECT_NEAR(rgb[2][0][1].item<float>(), 0.2f, 1e-6);

  // Grey images become three equal channels.
  cv::Mat grey(4, 4, CV_8UC1, cv::Scalar(128));
  ASSERT_TRUE(cv::imwrite(dir + "/g.png", grey));
  at::Tensor g = ReadImageRgb(dir + "/g.png");
  EXPECT_EQ(g.size(0), 3);
  EXPECT_NEAR(g[1][3][3].item<float>(), 128.0f / 255.0f, 1e-6);
  std::filesystem::remove_all(dir);
}

TEST(Image, NormalisationAndResize) {
  at::Tensor x = torch::full({3, 4, 6}, 0.5f);
  at::Tensor n = NormalizeImageNet(x);
  EXPECT_NEAR(n[0][0][0].item<float>(), (0.5 - 0.485) / 0.229, 1e-6);
  EXPECT_NEAR(n[2][3][5].item<float>(), (0.5 - 0.406) / 0.225, 1e-6);
  // Constant images stay constant under (antialiased) resizing; sizes as asked.
  at::Tensor r = ResizeImage(x, 14, 28);
  EXPECT_EQ(r.sizes(), (std::vector<int64_t>{3, 14, 28}));
  EXPECT_NEAR(r.min().item<float>(), 0.5f, 1e-6);
  EXPECT_NEAR(r.max().item<float>(), 0.5f, 1e-6);
  // Halving stripes 0 1 0 1 with PIL's antialiased bilinear: output pixel 0 is centred at input
  // x = 1.0 with a triangle of half-width 2 -> weights 0.75, 0.75, 0.25 on pixels 0, 1, 2, so
  // (0 * .75 + 1 * .75 + 0 * .25) / 1.75 = 3/7; pixel 1 by symmetry (.25, .75, .75 on 1, 2, 3)
  // gives (.25 + .75) / 1.75 = 4/7.
  at::Tensor c = torch::tensor({0.f, 1.f, 0.f, 1.f}).repeat({3, 4, 1});  // (3, 4, 4) stripes
  at::Tensor h = ResizeImage(c, 4, 2);
  EXPECT_NEAR(h[0][0][0].item<float>(), 3.0f / 7.0f, 1e-6);
  EXPECT_NEAR(h[1][2][1].item<float>(), 4.0f / 7.0f, 1e-6);
  EXPECT_TRUE(ResizeImage(x, 4, 6).is_same(x));
}

TEST(Image, ErrorsNameTheFile) {
  const std::string dir = test::MakeTempDir("image-bad");
  { std::ofstream(dir + "/broken.jpg") << "not a jpeg"; }
  for (const std::string& p : {dir + "/broken.jpg", dir + "/missing.png"}) {
    try {
      ReadImageRgb(p);
      FAIL() << "no error for " << p;
    } catch (const rim::Error& e) {
      EXPECT_NE(std::string(e.what()).find(p), std::string::npos) << e.what();
    }
  }
  std::filesystem::remove_all(dir);
}

TEST(Image, ListImagesSortedAndFiltered) {
  const std::string dir = test::MakeTempDir("image-list");
  std::filesystem::create_directories(dir + "/sub");
  for (const char* n : {"b.PNG", "a.jpg", "notes.txt", "sub/c.png"})
    std::ofstream(dir + "/" + n) << "x";
  EXPECT_EQ(ListImages(dir), (std::vector<std::string>{"a.jpg", "b.PNG"}));
  EXPECT_EQ(ListImages(dir, true), (std::vector<std::string>{"a.jpg", "b.PNG", "sub/c.png"}));
  EXPECT_THROW(ListImages(dir + "/nope"), rim::Error);
  std::filesystem::remove_all(dir);
}

}  // namespace
}  // namespace rim
