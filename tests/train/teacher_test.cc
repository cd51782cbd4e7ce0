// Teacher training on rendered correspondences, on a tiny synthetic pair set: nadir views of a
// procedurally textured ground plane (exact coordinate maps). A few steps lower the losses and
// raise the held-out match precision; a killed run resumes to the same weights; the checkpoints
// load back by name.
#include "train/teacher.h"

#include <gtest/gtest.h>
#include <opencv2/imgcodecs.hpp>
#include <torch/torch.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <nlohmann/json.hpp>

#include "data/core/check.h"
#include "data/core/random.h"
#include "infer/nets/rim_model.h"
#include "infer/weights/load.h"
#include "infer/weights/state_dict.h"
#include "tests/test_util.h"

namespace rim::train {
namespace {

constexpr int kW = 70, kH = 56;

// Value noise of the ground texture: three octaves of bilinearly interpolated hashed values.
double Noise(double x, double y, int channel) {
  double v = 0, amp = 0.6;
  for (int octave = 0; octave < 3; ++octave) {
    const double cell = 3.0 / (1 << octave);
    const double gx = x / cell, gy = y / cell;
    const int64_t ix = static_cast<int64_t>(std::floor(gx)),
                  iy = static_cast<int64_t>(std::floor(gy));
    const double fx = gx - ix, fy = gy - iy;
    auto h = [&](int64_t i, int64_t j) {
      return (SplitMix64((static_cast<uint64_t>(i) * 73856093u) ^
                         (static_cast<uint64_t>(j) * 19349663u) ^
                         (static_cast<uint64_t>(channel * 7 + octave) << 40)) >>
              11) *
             (1.0 / 9007199254740992.0);
    };
    v += amp * ((1 - fy) * ((1 - fx) * h(ix, iy) + fx * h(ix + 1, iy)) +
                fy * ((1 - fx) * h(ix, iy + 1) + fx * h(ix + 1, iy + 1)));
    amp *= 0.5;
  }
  return std::clamp(v, 0.0, 1.0);
}

// A nadir view over the plane z = 0 from (x, y, 40) with yaw `yaw_deg`: writes the image and the
// coordinate map, returns their paths.
std::pair<std::string, std::string> View(const std::string& dir, const std::string& id, double x,
                                         double y, double yaw_deg) {
  const PinholeCamera cam = PinholeCamera::FromFocal(kW, kH, 60.0);
  const double c = std::cos(yaw_deg * M_PI / 180), s = std::sin(yaw_deg * M_PI / 180);
  Eigen::Matrix3d r;  // columns: camera x, y, z in the world (z up); nadir, image x rotated by yaw
  r << c, s, 0, -s, c, 0, 0, 0, -1;
  r.col(1) = r.col(2).cross(r.col(0));
  const Rigid3d pose(r, Eigen::Vector3d(x, y, 40));
  cv::Mat img(kH, kW, CV_8UC3);
  std::vector<float> depth;
  for (int row = 0; row < kH; ++row) {
    for (int col = 0; col < kW; ++col) {
      const Eigen::Vector3d d = r * cam.PixelRay(col, row);
      const double t = -40 / d.z();
      const Eigen::Vector3d p = pose.translation + t * d;
      depth.push_back(static_cast<float>(t));
      for (int ch = 0; ch < 3; ++ch)
        img.at<cv::Vec3b>(row, col)[ch] = static_cast<uint8_t>(255 * Noise(p.x(), p.y(), ch));
    }
  }
  const std::string image = dir + "/" + id + ".png", coords = dir + "/" + id + ".rcm";
  cv::imwrite(image, img);
  CoordinateMap::FromDepth(cam, pose, Eigen::Vector3d::Zero(), depth).Write(coords);
  return {image, coords};
}

struct PairSet {
  std::vector<TeacherPair> train, val;
};

const PairSet& Pairs() {
  static const PairSet set = [] {
    const std::string dir = test::MakeTempDir("teacher_pairs");
    PairSet s;
    auto pair = [&](std::vector<TeacherPair>& out, const std::string& id, double x, double y,
                    double dx, double dy, double yaw) {
      const auto a = View(dir, id + "a", x, y, 0), b = View(dir, id + "b", x + dx, y + dy, yaw);
      out.push_back({a.first, a.second, b.first, b.second});
    };
    for (int i = 0; i < 6; ++i)
      pair(s.train, "t" + std::to_string(i), 37.0 * i, 11.0 * i, 6 + i, 3 - i, 4.0 * (i - 3));
    for (int i = 0; i < 3; ++i)
      pair(s.val, "v" + std::to_string(i), -300 - 41.0 * i, 150, 5, -4 + i, 5.0 * (1 - i));
    return s;
  }();
  return set;
}

TeacherOptions Tiny(const std::string& out) {
  TeacherOptions o;
  o.height = kH;
  o.width = kW;
  o.batch = 2;
  o.lr = 2e-3;
  o.num_keypoints = 96;
  o.detector_targets = 64;
  o.val_keypoints = 48;
  o.progress = false;
  o.out_dir = out;
  o.checkpoint_every = 1000;  // the end of a run (or of a killed run's max_steps) still saves
  o.seed = 3;
  return o;
}

std::vector<nlohmann::json> Log(const std::string& dir) {
  std::vector<nlohmann::json> out;
  std::ifstream in(dir + "/teacher_log.jsonl");
  std::string line;
  while (std::getline(in, line)) {
    auto j = nlohmann::json::parse(line);
    if (j.contains("loss")) out.push_back(j);
  }
  return out;
}

TEST(Teacher, TrainingLowersLossesAndRaisesPrecision) {
  const std::string dir = test::MakeTempDir("teacher_train");
  TeacherModels m = MakeTeacherModels("tiny", 1);
  TeacherOptions o = Tiny(dir);
  o.epochs = 8;  // 3 steps per epoch
  const TeacherReport r = TrainTeacher(m, Pairs().train, Pairs().val, o);
  EXPECT_EQ(r.steps, 24);
  const auto log = Log(dir);
  ASSERT_EQ(log.size(), 24u);
  auto mean = [&](const char* key, size_t from, size_t to) {
    double s = 0;
    for (size_t i = from; i < to; ++i) s += log[i][key].get<double>();
    return s / static_cast<double>(to - from);
  };
  EXPECT_LT(mean("descriptor_loss", 18, 24), 0.8 * mean("descriptor_loss", 0, 3));
  EXPECT_LT(mean("detector_loss", 18, 24), mean("detector_loss", 0, 3));
  std::cout << "precision " << r.before.precision << " -> " << r.after.precision
            << ", correct/pair " << r.before.correct << " -> " << r.after.correct
            << ", repeatability " << r.before.repeatability << " -> " << r.after.repeatability
            << " (corners " << r.after.corner_repeatability << "), descriptor loss "
            << mean("descriptor_loss", 0, 3) << " -> " << mean("descriptor_loss", 18, 24)
            << ", detector loss " << mean("detector_loss", 0, 3) << " -> "
            << mean("detector_loss", 18, 24) << "\n";
  EXPECT_EQ(r.before.pairs, 3);
  EXPECT_GT(r.after.precision, r.before.precision + 0.1)
      << "precision " << r.before.precision << " -> " << r.after.precision;
  EXPECT_GT(r.after.correct, r.before.correct);
  EXPECT_GT(r.after.corner_repeatability,
            0.3);  // the planar scene keeps Shi-Tomasi corners repeatable
  EXPECT_TRUE(std::filesystem::exists(r.descriptor_checkpoint));
  EXPECT_TRUE(std::filesystem::exists(r.detector_checkpoint));

  // The checkpoints load back by name (descriptor with its ViT) and give the same outputs.
  TeacherModels back =
      LoadTeacherModels("tiny", 99, r.descriptor_checkpoint, "", r.detector_checkpoint);
  back.descriptor->eval();
  back.detector->eval();
  torch::NoGradGuard ng;
  const at::Tensor x = torch::randn({1, 3, kH, kW});
  EXPECT_TRUE(torch::allclose(back.descriptor->forward(x), m.descriptor->forward(x), 1e-5, 1e-5));
  EXPECT_TRUE(torch::allclose(back.detector->forward(x), m.detector->forward(x), 1e-5, 1e-5));
  nets::DedodeDetector det = LoadTeacherDetector(r.detector_checkpoint);
  EXPECT_TRUE(torch::allclose(det->forward(x), m.detector->forward(x), 1e-5, 1e-5));
}

TEST(Teacher, KilledRunResumesToTheSameWeights) {
  const std::string dir = test::MakeTempDir("teacher_resume");
  TeacherOptions o = Tiny(dir + "/full");
  o.epochs = 2;
  TeacherModels full = MakeTeacherModels("tiny", 5);
  TrainTeacher(full, Pairs().train, {}, o);

  o.out_dir = dir + "/killed";
  o.max_steps = 2;
  TeacherModels first = MakeTeacherModels("tiny", 5);
  TrainTeacher(first, Pairs().train, {}, o);
  o.max_steps = 0;
  TeacherModels resumed =
      MakeTeacherModels("tiny", 77);  // a fresh process: the checkpoint restores
  const TeacherReport r = TrainTeacher(resumed, Pairs().train, {}, o);
  EXPECT_EQ(r.resumed_from, 2);
  EXPECT_EQ(r.steps, 6);
  const weights::TensorMap fd = weights::StateDict(*full.descriptor),
                           rd = weights::StateDict(*resumed.descriptor);
  for (const auto& [k, t] : fd.items())
    EXPECT_TRUE(at::equal(t, rd.At(k))) << "descriptor " << k << " differs";
  const weights::TensorMap ft = weights::StateDict(*full.detector),
                           rt = weights::StateDict(*resumed.detector);
  for (const auto& [k, t] : ft.items())
    EXPECT_TRUE(at::equal(t, rt.At(k))) << "detector " << k << " differs";
}

// The official checkpoint formats (the parity fixtures: DeDoDe-G with a VGG11 stream and a small
// ViT, detector L's decoder on VGG11-BN, all under DeDoDe's key names) load, fine-tune and save
// back under the same names.
TEST(Teacher, FineTunesOfficialFormatWeights) {
  const std::string cases = test::ReferenceDir() + "/cases";
  const std::string desc = cases + "/dedode_descriptor_G/weights.pth",
                    vit = cases + "/dedode_descriptor_G/dinov2_weights.pth",
                    det = cases + "/dedode_detector/weights.pth";
  if (!std::filesystem::exists(desc) || !std::filesystem::exists(det))
    GTEST_SKIP() << "no DeDoDe fixtures under " << cases;
  TeacherModels m = LoadTeacherModels("paper", 0, desc, vit, det);
  EXPECT_EQ(m.vit->config().embed_dim, 192);
  EXPECT_EQ(m.detector->options().vgg_depth, 11);
  const weights::TensorMap official =
      weights::ExtractStateDict(weights::ReadTensorFile(desc).tensors);
  const std::string dir = test::MakeTempDir("teacher_official");
  TeacherOptions o = Tiny(dir);
  o.max_steps = 1;
  o.batch = 1;
  const weights::TensorMap before = [&] {
    weights::TensorMap b;
    const weights::TensorMap s = weights::StateDict(*m.descriptor);
    for (const auto& [k, t] : s.items()) b.Set(k, t.clone());
    return b;
  }();
  const TeacherReport r = TrainTeacher(m, Pairs().train, {}, o);
  EXPECT_EQ(r.steps, 1);
  const weights::TensorFile saved = weights::ReadTensorFile(r.descriptor_checkpoint);
  int changed = 0;
  for (const auto& [k, t] : official.items()) {
    ASSERT_TRUE(saved.tensors.Contains(k)) << k << " missing from the saved descriptor";
    EXPECT_EQ(saved.tensors.At(k).sizes(), t.sizes()) << k;
    changed += !at::equal(saved.tensors.At(k).to(torch::kFloat), before.At(k));
  }
  EXPECT_GT(changed, 0);
  EXPECT_TRUE(saved.tensors.Contains("dinov2.cls_token"));
  // What train/distill.h and the localiser read back.
  TeacherModels back =
      LoadTeacherModels("paper", 0, r.descriptor_checkpoint, "", r.detector_checkpoint);
  EXPECT_EQ(back.vit->config().embed_dim, 192);
}

TEST(Teacher, ChecksOptionsAndInputs) {
  TeacherModels m = MakeTeacherModels("tiny", 1);
  TeacherOptions o = Tiny("");
  EXPECT_THROW(TrainTeacher(m, {}, {}, o), Error);
  o.match_fraction = 0;
  EXPECT_THROW(TrainTeacher(m, Pairs().train, {}, o), Error);
  o = Tiny("");
  o.train_descriptor = o.train_detector = false;
  EXPECT_THROW(TrainTeacher(m, Pairs().train, {}, o), Error);
  EXPECT_THROW(MakeTeacherModels("huge", 0), Error);
  // The tiny detector is the tiny RIM model's, so the demo assembles it without conversion.
  const nets::DedodeDetectorOptions t = TinyDedodeDetectorOptions();
  EXPECT_EQ(t.vgg_depth, 11);
  EXPECT_EQ(t.stages.size(), 4u);
}

}  // namespace
}  // namespace rim::train
