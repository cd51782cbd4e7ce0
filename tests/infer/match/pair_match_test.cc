#include "infer/match/pair_match.h"

#include <gtest/gtest.h>
#include <torch/torch.h>

#include <filesystem>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <sstream>

#include "data/core/check.h"
#include "data/core/fs.h"
#include "tests/test_util.h"

namespace rim::match {
namespace {

// A textured image (smooth random blobs) written as PNG.
void WriteTexture(const std::string& path, int width, int height, uint64_t seed) {
  cv::Mat small(8, 8, CV_8UC3), image;
  cv::RNG rng(seed);
  rng.fill(small, cv::RNG::UNIFORM, 0, 255);
  cv::resize(small, image, cv::Size(width, height), 0, 0, cv::INTER_CUBIC);
  ASSERT_TRUE(cv::imwrite(path, image));
}

class PairMatchTest : public ::testing::Test {
 protected:
  void SetUp() override { dir_ = test::MakeTempDir("pair_match"); }
  void TearDown() override { std::filesystem::remove_all(dir_); }
  PairMatchOptions Options(const std::string& local) const {
    PairMatchOptions o;
    o.image_a = dir_ + "/a.png";
    o.image_b = dir_ + "/a.png";
    o.out = dir_ + "/out_" + local;
    o.local = local;
    o.preset = "tiny";
    o.height = o.width = 56;
    o.num_keypoints = 64;
    return o;
  }
  std::string dir_;
};

// An image matched with itself: the same keypoints on both sides, so every mutual nearest
// neighbour of distinct descriptors pairs a keypoint with itself, at the same pixel.
TEST_F(PairMatchTest, SelfMatchGivesIdenticalPixelsInTheOriginalFrame) {
  WriteTexture(dir_ + "/a.png", 150, 90, 1);
  for (const std::string local : {"rim", "dedode-b", "dedode-g"}) {
    PairMatchOptions o = Options(local);
    o.matcher = "mnn";
    PairMatchResult r = MatchImagePair(o);
    EXPECT_EQ(r.width_a, 150);
    EXPECT_EQ(r.height_a, 90);
    ASSERT_EQ(r.keypoints_a.sizes(), (std::vector<int64_t>{64, 2}));
    EXPECT_TRUE(torch::equal(r.keypoints_a, r.keypoints_b)) << local;
    ASSERT_GT(r.pairs.size(0), 0) << local;
    EXPECT_TRUE(torch::equal(r.pairs.select(1, 0), r.pairs.select(1, 1))) << local;
    // OpenCV pixels of the 150 x 90 original: inside [-0.5, W - 0.5] x [-0.5, H - 0.5].
    EXPECT_GE(r.keypoints_a.min().item<float>(), -0.5f);
    EXPECT_LE(r.keypoints_a.select(1, 0).max().item<float>(), 149.5f);
    EXPECT_LE(r.keypoints_a.select(1, 1).max().item<float>(), 89.5f);
    // The 56-pixel network grid maps to the original by scaling the extent: x = (c + 0.5) * 150 /
    // 56 - 0.5 for an integer column c.
    const at::Tensor col = (r.keypoints_a.select(1, 0) + 0.5) * 56.0 / 150.0 - 0.5;
    EXPECT_LT((col - col.round()).abs().max().item<double>(), 1e-3) << local;

    WritePairMatches(o, r);
    const std::string csv = ReadFileToString(o.out + "/matches.csv");
    std::istringstream lines(csv);
    std::string header;
    std::getline(lines, header);
    EXPECT_EQ(header, "index,xa,ya,xb,yb,score");
    int rows = 0;
    for (std::string line; std::getline(lines, line);) ++rows;
    EXPECT_EQ(rows, r.pairs.size(0));
    nlohmann::json j = nlohmann::json::parse(ReadFileToString(o.out + "/matches.json"));
    EXPECT_EQ(j.at("num_matches").get<int64_t>(), r.pairs.size(0));
    EXPECT_EQ(j.at("matches").size(), size_t(r.pairs.size(0)));
    cv::Mat png = cv::imread(o.out + "/matches.png");
    EXPECT_EQ(png.cols, 300);
    EXPECT_EQ(png.rows, 90);
  }
}

TEST_F(PairMatchTest, BadInputFailsClearly) {
  PairMatchOptions o = Options("rim");
  o.image_a = dir_ + "/missing.png";
  WriteTexture(dir_ + "/a.png", 64, 64, 2);
  try {
    MatchImagePair(o);
    ADD_FAILURE() << "expected rim::Error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("missing.png"), std::string::npos) << e.what();
  }
  o = Options("sift");
  EXPECT_THROW(o.Check(), Error);
  o = Options("rim");
  o.height = 50;
  EXPECT_THROW(o.Check(), Error);
  // A non-RimModel file as --weights of --local rim.
  o = Options("rim");
  o.weights = dir_ + "/a.png";
  EXPECT_THROW(MatchImagePair(o), Error);
}

}  // namespace
}  // namespace rim::match
