#include "train/distill.h"

#include <gtest/gtest.h>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <torch/torch.h>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>

#include "data/core/check.h"
#include "infer/nets/dedode_config.h"
#include "infer/weights/safetensors.h"
#include "infer/weights/state_dict.h"
#include "data/core/strings.h"
#include "tests/test_util.h"

namespace rim::train {
namespace {

constexpr int kSize = 56;

// Images cut from one smooth random texture at shifted windows: neighbours overlap, so the
// teacher finds matches between them.
std::vector<std::string> MakeImages(const std::string& dir, int count) {
  cv::RNG rng(11);
  cv::Mat base(24, 24 + 2 * count, CV_8UC3);
  rng.fill(base, cv::RNG::UNIFORM, 0, 255);
  cv::Mat big;
  cv::resize(base, big, cv::Size(base.cols * 6, base.rows * 6), 0, 0, cv::INTER_CUBIC);
  std::vector<std::string> out;
  for (int i = 0; i < count; ++i) {
    cv::Mat img = big(cv::Rect(i * 12, 10, kSize * 2, kSize * 2)).clone();
    const std::string path = dir + "/img" + std::to_string(i) + ".png";
    cv::imwrite(path, img);
    out.push_back(path);
  }
  return out;
}

struct Models {
  nets::VprModel retriever{nullptr};
  DistillTeacher teacher;
  nets::RimStudent student{nullptr};
};

Models MakeModels(int64_t descriptor_dim = 32) {
  Models s;
  torch::manual_seed(3);
  s.retriever = nets::VprModel(nets::VprModelConfig::Tiny());
  s.retriever->eval();
  s.teacher = MakeDistillTeacher("tiny", 5, descriptor_dim);
  s.student = MakeDistillStudent("tiny", s.retriever, s.teacher, 7);
  return s;
}

DistillOptions TinyOptions(const std::string& out) {
  DistillOptions o;
  o.height = o.width = kSize;
  o.batch = 2;
  o.epochs = 2;
  o.lr = 1e-3;
  o.progress = false;
  o.out_dir = out;
  o.checkpoint_every = 1;
  o.seed = 5;
  o.val_stride = 4;
  o.val_agree_px = 4;
  o.val_batch = 2;
  o.cache_half = false;
  return o;
}

std::vector<DistillPair> Pairs(const std::vector<std::string>& images) {
  std::vector<DistillPair> p;
  for (size_t i = 0; i + 1 < images.size(); i += 2)
    p.push_back({images[i], images[i + 1], "ref-ref"});
  return p;
}

weights::TensorMap Clone(const torch::nn::Module& m) {
  weights::TensorMap out;
  const weights::TensorMap state = weights::StateDict(m);
  for (const auto& [k, t] : state.items()) out.Set(k, t.clone());
  return out;
}

TEST(Distill, OnlyTheDecoderChangesAndGlobalDescriptorsStayBitIdentical) {
  const std::string dir = test::MakeTempDir("distill_eq9");
  auto images = MakeImages(dir, 6);
  Models s = MakeModels();
  const at::Tensor before = EncodeImages(s.retriever, images, kSize, kSize, 4, nullptr, false);
  const weights::TensorMap retriever0 = Clone(*s.retriever), student0 = Clone(*s.student);
  const weights::TensorMap teacher0 = Clone(*s.teacher.descriptor), vit0 = Clone(*s.teacher.vit);
  DistillOptions o = TinyOptions("");
  DistillReport r = TrainDistill(s.retriever, s.student, s.teacher, images, {}, o);
  EXPECT_EQ(r.steps, 6);  // 6 images / batch 2 x 2 epochs
  // Eq. (8): g_after(I) == g_before(I), bit for bit; nothing of the retriever or teacher moved.
  const at::Tensor after = EncodeImages(s.retriever, images, kSize, kSize, 4, nullptr, false);
  EXPECT_TRUE(at::equal(before, after));
  for (const auto& [name, ref, now] :
       {std::tuple{"retriever", &retriever0, weights::StateDict(*s.retriever)},
        std::tuple{"teacher", &teacher0, weights::StateDict(*s.teacher.descriptor)},
        std::tuple{"teacher vit", &vit0, weights::StateDict(*s.teacher.vit)}}) {
    for (const auto& [k, t] : now.items())
      EXPECT_TRUE(at::equal(t, ref->At(k))) << name << " " << k << " changed";
  }
  // In the student, only the decoder changed (VGG weights and BN statistics untouched).
  int changed = 0, decoder_params = 0;
  const weights::TensorMap st = weights::StateDict(*s.student);
  for (const auto& [k, t] : st.items()) {
    if (StartsWith(k, "encoder.")) {
      EXPECT_TRUE(at::equal(t, student0.At(k))) << k << " is frozen but changed";
    } else if (k.find("running") == std::string::npos &&
               k.find("num_batches") == std::string::npos) {
      ++decoder_params;
      changed += !at::equal(t, student0.At(k));
    }
  }
  EXPECT_GT(changed, decoder_params * 9 / 10);
  EXPECT_GT(r.final_loss, 0.0);
}

TEST(Distill, ValidationCosineAndAgreementRiseAboveInitialisation) {
  const std::string dir = test::MakeTempDir("distill_rise");
  auto images = MakeImages(dir, 6);
  Models s = MakeModels();
  DistillOptions o = TinyOptions(dir + "/run");
  o.epochs = 15;
  o.checkpoint_every = 100;
  DistillReport r = TrainDistill(s.retriever, s.student, s.teacher, images, Pairs(images), o);
  EXPECT_EQ(r.initial.pairs, 3);
  EXPECT_GT(r.initial.teacher_matches, 10.0);
  EXPECT_GT(r.final_metrics.cosine, r.initial.cosine + 0.2)
      << r.initial.cosine << " -> " << r.final_metrics.cosine;
  // A random tiny teacher's field is smooth (its pixels share most of their direction), so 45
  // steps reproduce its geometry (inliers) before its exact MNN choices: agreement must not fall.
  EXPECT_GE(r.final_metrics.agreement, r.initial.agreement);
  EXPECT_GT(r.final_metrics.student_inliers, 0.5 * r.final_metrics.teacher_inliers);
  EXPECT_GT(r.final_metrics.teacher_inliers, 10.0);
  EXPECT_GE(r.best.cosine, r.final_metrics.cosine - 1e-12);
  // The kept checkpoint is the best validation one and loads as a RimStudent.
  ASSERT_TRUE(std::filesystem::exists(r.best_checkpoint));
  nets::RimStudent best = nets::LoadRimStudent(r.best_checkpoint);
  DistillOptions vo = o;
  DistillMetrics again = ValidateDistill(s.retriever, best, s.teacher, Pairs(images), vo);
  EXPECT_NEAR(again.cosine, r.best.cosine, 1e-5);
  std::ifstream log(dir + "/run/distill_log.jsonl");
  std::string line;
  int lines = 0;
  while (std::getline(log, line)) ++lines;
  EXPECT_EQ(lines, 1 + r.steps + 15);  // initial validation, steps, one validation per epoch
}

TEST(Distill, KilledRunResumesToTheSameWeights) {
  const std::string dir = test::MakeTempDir("distill_resume");
  auto images = MakeImages(dir, 5);
  DistillOptions o = TinyOptions(dir + "/full");
  o.epochs = 2;  // 3 batches per epoch (the last holds one image), 6 steps
  o.validate_every = 2;
  {
    Models s = MakeModels();
    DistillReport r = TrainDistill(s.retriever, s.student, s.teacher, images, Pairs(images), o);
    EXPECT_EQ(r.steps, 6);
  }
  o.out_dir = dir + "/killed";
  o.max_steps = 3;
  {
    Models s = MakeModels();
    TrainDistill(s.retriever, s.student, s.teacher, images, Pairs(images), o);
  }
  o.max_steps = 0;
  Models s = MakeModels();  // a fresh process: new models, the checkpoint restores the student
  torch::manual_seed(999);
  DistillReport r = TrainDistill(s.retriever, s.student, s.teacher, images, Pairs(images), o);
  EXPECT_EQ(r.resumed_from, 3);
  for (const char* file : {"student_last.safetensors", "student.safetensors"}) {
    const auto a = weights::ReadSafetensors(dir + "/full/" + file),
               b = weights::ReadSafetensors(dir + "/killed/" + file);
    ASSERT_EQ(a.tensors.size(), b.tensors.size());
    for (const auto& [k, t] : a.tensors.items())
      EXPECT_TRUE(at::equal(t, b.tensors.At(k))) << file << " " << k;
    EXPECT_EQ(a.metadata.at("step"), b.metadata.at("step")) << file;
  }
}

// Issue 30, item 4: --max-steps before the first validation used to report "best (step 0):
// cosine 0" while student.safetensors was the last step's; the report names the last step and
// its final validation.
TEST(Distill, BestWithoutAValidationIsTheLastStep) {
  const std::string dir = test::MakeTempDir("distill_best_last");
  auto images = MakeImages(dir, 5);
  DistillOptions o = TinyOptions(dir + "/run");
  o.epochs = 2;  // 3 steps per epoch: the first validation would run after step 3
  o.max_steps = 2;
  Models s = MakeModels();
  DistillReport r = TrainDistill(s.retriever, s.student, s.teacher, images, Pairs(images), o);
  EXPECT_FALSE(r.best_validated);
  EXPECT_EQ(r.best_step, 2);
  EXPECT_GT(r.final_metrics.pairs, 0);
  EXPECT_EQ(r.best.cosine, r.final_metrics.cosine);
  EXPECT_NE(r.best.cosine, 0.0);
  EXPECT_EQ(weights::ReadSafetensors(r.best_checkpoint).metadata.at("step"), "2");
}

// Issue 30, item 10: all three loss weights 0 trained on a loss of 0.
TEST(Distill, AllLossWeightsZeroIsRefused) {
  DistillOptions o = TinyOptions("");
  o.loss.lambda_mse = o.loss.lambda_cos = o.loss.lambda_sgn = 0;
  EXPECT_NE(test::ErrorOf([&] { o.Check(); }).find("are all 0"), std::string::npos);
  o.loss.lambda_sgn = 0.1;
  EXPECT_EQ(test::ErrorOf([&] { o.Check(); }), "");
}

TEST(Distill, CachedTokensGiveTheSameStepAsRecomputing) {
  const std::string dir = test::MakeTempDir("distill_cache");
  auto images = MakeImages(dir, 4);
  DistillOptions o = TinyOptions("");
  o.batch = 4;
  o.epochs = 1;
  Models a = MakeModels(), b = MakeModels();
  DistillReport ra = TrainDistill(a.retriever, a.student, a.teacher, images, {}, o);
  o.cache_tokens = false;
  DistillReport rb = TrainDistill(b.retriever, b.student, b.teacher, images, {}, o);
  EXPECT_EQ(ra.steps, 1);
  EXPECT_NEAR(ra.final_loss, rb.final_loss, 1e-5 * rb.final_loss);
  EXPECT_GT(ra.cache_seconds, 0.0);
  EXPECT_EQ(rb.cache_seconds, 0.0);
  // float16 caches: the measured error is small and reported.
  o.cache_tokens = true;
  o.cache_half = true;
  Models c = MakeModels();
  DistillReport rc = TrainDistill(c.retriever, c.student, c.teacher, images, {}, o);
  EXPECT_EQ(rc.half_error.images, 4);
  EXPECT_GT(rc.half_error.teacher_token_rel, 0.0);
  EXPECT_LT(rc.half_error.teacher_token_rel, 1e-3);
  EXPECT_GT(rc.half_error.teacher_map_cos_mean, 0.999);
  EXPECT_NEAR(rc.final_loss, rb.final_loss, 1e-2 * rb.final_loss);
}

TEST(Distill, GradientReducerSeesTheDecoderParametersBeforeTheStep) {
  const std::string dir = test::MakeTempDir("distill_reduce");
  auto images = MakeImages(dir, 4);
  Models s = MakeModels();
  const weights::TensorMap before = Clone(*s.student);
  DistillOptions o = TinyOptions("");
  o.epochs = 1;
  o.weight_decay = 0;
  int calls = 0;
  size_t seen = 0;
  // A reducer that zeroes every gradient (as if the other ranks cancelled it): AdamW without
  // weight decay then leaves the weights where they were.
  TrainDistill(s.retriever, s.student, s.teacher, images, {}, o,
               [&](const std::vector<at::Tensor>& params) {
                 ++calls;
                 seen = params.size();
                 for (const auto& p : params) {
                   ASSERT_TRUE(p.grad().defined());
                   p.grad().zero_();
                 }
               });
  EXPECT_EQ(calls, 2);
  EXPECT_EQ(seen, StudentTrainableParameters(s.student).size());
  const weights::TensorMap after = weights::StateDict(*s.student);
  for (const auto& [k, t] : after.items()) {
    if (k.find("running") != std::string::npos || k.find("num_batches") != std::string::npos)
      continue;
    EXPECT_TRUE(at::equal(t, before.At(k))) << k;
  }
}

TEST(Distill, TeacherAndStudentCheckpointsRoundTrip) {
  const std::string dir = test::MakeTempDir("distill_ckpt");
  Models s = MakeModels();
  // Our teacher file: descriptor state dict + "dinov2.*" + both configs in the metadata.
  weights::TensorMap t = weights::StateDict(*s.teacher.descriptor);
  const weights::TensorMap vit = weights::StateDict(*s.teacher.vit);
  for (const auto& [k, v] : vit.items()) t.Set("dinov2." + k, v);
  nlohmann::json cfg = {
      {"descriptor", nets::DedodeDescriptorOptionsToJson(s.teacher.descriptor->options())},
      {"dinov2", s.teacher.vit->config().ToJson()}};
  weights::WriteSafetensors(dir + "/teacher.safetensors", t, {{"config", cfg.dump()}});
  DistillTeacher back = LoadDistillTeacher(dir + "/teacher.safetensors", "");
  // Official layout: no config, the ViT in its own file; options read from the shapes.
  weights::WriteSafetensors(dir + "/descriptor.safetensors",
                            weights::StateDict(*s.teacher.descriptor));
  weights::WriteSafetensors(dir + "/vit.safetensors", vit);
  DistillTeacher official =
      LoadDistillTeacher(dir + "/descriptor.safetensors", dir + "/vit.safetensors");
  EXPECT_EQ(nets::DedodeDescriptorOptionsToJson(official.descriptor->options()),
            nets::DedodeDescriptorOptionsToJson(s.teacher.descriptor->options()));
  torch::NoGradGuard ng;
  at::Tensor x = torch::randn({1, 3, kSize, kSize});
  const at::Tensor ref = s.teacher.descriptor->forward(x);
  EXPECT_TRUE(at::equal(back.descriptor->forward(x), ref));
  // (The ViT's config is inferred as for the official models, heads = width / 64; the tiny ViT has
  // 32-wide heads, so compare the descriptor on the reference tokens.)
  EXPECT_EQ(official.vit->config().embed_dim, s.teacher.vit->config().embed_dim);
  EXPECT_EQ(official.vit->config().depth, s.teacher.vit->config().depth);
  const at::Tensor tokens_t = s.teacher.descriptor->PatchTokens(x);
  EXPECT_TRUE(at::equal(
      official.descriptor->Decode(official.descriptor->vgg()->forward(x), tokens_t), ref));
  EXPECT_THROW(LoadDistillTeacher(dir + "/descriptor.safetensors", ""), rim::Error);
  // Student: state dict + options; same dense map after the round trip.
  nets::SaveRimStudent(dir + "/student.safetensors", s.student);
  nets::RimStudent sb = nets::LoadRimStudent(dir + "/student.safetensors");
  at::Tensor tokens = torch::randn({1, 64, kSize / 14, kSize / 14});
  EXPECT_TRUE(at::equal(sb->forward(x, tokens), s.student->forward(x, tokens)));
  // The fresh student's VGG stream is the teacher's (one shared VGG pass in training).
  const weights::TensorMap sv = weights::StateDict(*s.student->vgg()),
                           tv = weights::StateDict(*s.teacher.descriptor->vgg());
  for (const auto& [k, v] : sv.items()) EXPECT_TRUE(at::equal(v, tv.At(k))) << k;
  // The paper student keeps RimStudent's ~5.6 M decoder.
  nets::RimStudentOptions paper =
      nets::RimStudentOptionsFromJson(nets::RimStudentOptionsToJson(nets::RimStudentOptions{}));
  EXPECT_EQ(nets::RimStudentOptionsToJson(paper),
            nets::RimStudentOptionsToJson(nets::RimStudentOptions{}));
}

// --linear-schedule: the learning rate decays linearly from lr to lr * end_factor over the
// schedule's steps (the per-step log records it); without it, it stays at lr.
TEST(Distill, LinearScheduleDecaysTheLearningRate) {
  const std::string dir = test::MakeTempDir("distill_schedule");
  auto images = MakeImages(dir, 4);
  for (bool linear : {true, false}) {
    Models s = MakeModels();
    const std::string out = dir + (linear ? "/linear" : "/constant");
    DistillOptions o = TinyOptions(out);  // 4 images, batch 2, 2 epochs: 4 steps
    o.linear_schedule = linear;
    o.end_factor = 0.25;
    TrainDistill(s.retriever, s.student, s.teacher, images, {}, o);
    std::ifstream log(out + "/distill_log.jsonl");
    std::vector<double> lr;
    for (std::string line; std::getline(log, line);) {
      const auto j = nlohmann::json::parse(line);
      if (j.contains("lr")) lr.push_back(j.at("lr").get<double>());
    }
    ASSERT_EQ(lr.size(), 4u);
    for (int i = 0; i < 4; ++i) {
      const double expected = linear ? o.lr * (1.0 - 0.75 * i / 3.0) : o.lr;
      EXPECT_NEAR(lr[size_t(i)], expected, 1e-12)
          << (linear ? "linear" : "constant") << " step " << i;
    }
  }
}

}  // namespace
}  // namespace rim::train
