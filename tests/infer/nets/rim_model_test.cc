#include "infer/nets/rim_model.h"

#include <gtest/gtest.h>
#include <torch/torch.h>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>

#include "data/core/check.h"
#include "infer/nets/keypoints.h"
#include "infer/weights/safetensors.h"
#include "infer/weights/state_dict.h"
#include "tests/infer/nets/backbone_counter.h"
#include "tests/test_util.h"

namespace rim::nets {
namespace {

using test::BackboneCallCounter;

RimModel TinyModel(uint64_t seed = 7) {
  RimModelSources sources;
  sources.preset = "tiny";
  sources.seed = seed;
  return BuildRimModel(sources);
}

at::Tensor Images(int64_t b, int64_t h, int64_t w) {
  torch::manual_seed(3);
  return torch::randn({b, 3, h, w});
}

using test::MaxAbs;

TEST(RimModel, OneBackbonePassPerForward) {
  RimModel model = TinyModel();
  torch::NoGradGuard no_grad;
  const at::Tensor x = Images(2, 56, 70);
  {
    BackboneCallCounter counter;
    RimOutput out = model->forward(x, 32);
    EXPECT_EQ(counter.count(), 1);
    ASSERT_TRUE(out.descriptors.defined());
  }
  {
    // The counter sees a second pass: the separate pipeline runs two.
    BackboneCallCounter counter;
    model->retriever()->forward(x);
    model->student()->forward(x, model->retriever()->backbone()->forward(x).features);
    EXPECT_EQ(counter.count(), 2);
  }
}

TEST(RimModel, GlobalDescriptorIsVprModelsBitForBit) {
  RimModel model = TinyModel();
  // A VprModel built alone from the same weights.
  VprModel vpr(model->config().retriever);
  {
    weights::TensorMap state = weights::StateDict(*model->retriever());
    weights::LoadStateDict(*vpr, state);
  }
  vpr->eval();
  c10::InferenceMode guard;
  const at::Tensor x = Images(2, 84, 56);
  RimOutput out = model->forward(x, 16);
  const at::Tensor expected = vpr->forward(x);
  ASSERT_EQ(out.global.sizes(), expected.sizes());
  EXPECT_TRUE(torch::equal(out.global, expected));
  EXPECT_NEAR(out.global.norm(2, 1).sub(1).abs().max().item<double>(), 0, 1e-5);
}

TEST(RimModel, DenseMapIsTheStudentOnTheSameTokens) {
  RimModel model = TinyModel();
  c10::InferenceMode guard;
  const at::Tensor x = Images(1, 56, 56);
  RimOutput out = model->forward(x, 20);
  const BackboneOutput tokens = model->retriever()->backbone()->forward(x);
  const at::Tensor expected = model->student()->forward(x, tokens.features);
  EXPECT_EQ(out.dense.sizes(), (std::vector<int64_t>{1, 256, 56, 56}));
  EXPECT_TRUE(torch::equal(out.dense, expected));
  // Tokens given as (B, N, C) rows give the same map (up to the memory layout's rounding).
  const at::Tensor rows = tokens.features.flatten(2).transpose(1, 2);
  EXPECT_LT(MaxAbs(model->student()->forward(x, rows), expected), 1e-5);
}

TEST(RimModel, KeypointsScoresAndDescriptors) {
  RimModel model = TinyModel();
  c10::InferenceMode guard;
  const int64_t h = 56, w = 84, n = 50;
  const at::Tensor x = Images(2, h, w);
  RimOutput out = model->forward(x, n);
  ASSERT_EQ(out.keypoints.sizes(), (std::vector<int64_t>{2, n, 2}));
  ASSERT_EQ(out.scores.sizes(), (std::vector<int64_t>{2, n}));
  ASSERT_EQ(out.descriptors.sizes(), (std::vector<int64_t>{2, n, 256}));
  // The detector's own detect() on the same image.
  Detections d = model->detector()->Detect(x, n);
  EXPECT_TRUE(torch::equal(out.keypoints, d.keypoints));
  EXPECT_TRUE(torch::equal(out.scores, d.confidence));
  // Scores descend; keypoints are pixel centres (i + 0.5) of the input grid.
  EXPECT_TRUE((out.scores.slice(1, 0, n - 1) >= out.scores.slice(1, 1)).all().item<bool>());
  const at::Tensor px = NormalizedToPixel(out.keypoints, w, h);
  EXPECT_LT(MaxAbs(px, px.round()), 1e-4);
  EXPECT_GE(px.min().item<double>(), -1e-4);
  EXPECT_LE(px.select(2, 0).max().item<double>(), w - 1 + 1e-4);
  EXPECT_LE(px.select(2, 1).max().item<double>(), h - 1 + 1e-4);
  // At a pixel centre the bilinear sample is the dense value itself.
  const at::Tensor cols = px.select(2, 0).round().to(torch::kLong);
  const at::Tensor rows = px.select(2, 1).round().to(torch::kLong);
  for (int64_t b = 0; b < 2; ++b) {
    const at::Tensor picked = out.dense[b].index({torch::indexing::Slice(), rows[b], cols[b]}).t();
    EXPECT_LT(MaxAbs(out.descriptors[b], picked), 1e-5);
  }
  // Without keypoints: global and dense only.
  RimOutput bare = model->forward(x, 0);
  EXPECT_FALSE(bare.keypoints.defined());
  EXPECT_TRUE(torch::equal(bare.global, out.global));
  // describe = false keeps the keypoints and skips the sampling.
  RimOutput nodesc = model->forward(x, n, false);
  EXPECT_FALSE(nodesc.descriptors.defined());
  EXPECT_TRUE(torch::equal(nodesc.keypoints, out.keypoints));
}

// CUDA variant: the same weights on a GPU give the CPU's outputs (float32 reductions in another
// order: global and dense to 1e-4, the same keypoints). Skips without a CUDA device.
TEST(RimModel, CudaForwardMatchesCpu) {
  if (!torch::cuda::is_available()) GTEST_SKIP() << "no CUDA device: CUDA variant skipped";
  RimModel model = TinyModel();
  c10::InferenceMode guard;
  const at::Tensor x = Images(2, 56, 84);
  const RimOutput cpu = model->forward(x, 50);
  model->to(torch::Device(torch::kCUDA));
  const RimOutput cuda = model->forward(x.to(torch::kCUDA), 50);
  ASSERT_TRUE(cuda.global.is_cuda());
  EXPECT_TRUE(test::AllNear(cuda.global, cpu.global, 1e-4));
  EXPECT_TRUE(test::AllNear(cuda.dense, cpu.dense, 1e-4, 1e-4));
  EXPECT_TRUE(torch::equal(cuda.keypoints.cpu(), cpu.keypoints));
  EXPECT_TRUE(test::AllNear(cuda.descriptors, cpu.descriptors, 1e-4, 1e-4));
}

TEST(RimModel, RejectsBadInput) {
  RimModel model = TinyModel();
  c10::InferenceMode guard;
  EXPECT_THROW(model->forward(torch::zeros({1, 3, 50, 56}), 10), Error);
  EXPECT_THROW(model->forward(torch::zeros({3, 56, 56}), 10), Error);
  EXPECT_THROW(model->forward(torch::zeros({1, 3, 56, 56}), -1), Error);
}

TEST(RimModel, ConfigJsonRoundTripAndPresets) {
  for (const std::string name : {"tiny", "paper"}) {
    RimModelConfig c = RimModelConfig::Preset(name);
    c.Check();
    EXPECT_EQ(RimModelConfig::FromJson(c.ToJson()).ToJson(), c.ToJson()) << name;
  }
  RimModelConfig paper = RimModelConfig::Paper();
  EXPECT_EQ(paper.student.token_dim, 768);
  EXPECT_EQ(paper.student.stages.front().refiner.hidden_dim, 512);  // the native-768 decoder
  EXPECT_EQ(paper.detector.stages.size(), 4u);
  EXPECT_EQ(paper.detector.stages.front().refiner.hidden_blocks, 8);  // detector L
  // A student whose width differs from the backbone's is refused.
  RimModelConfig bad = RimModelConfig::Tiny();
  bad.student.token_dim = 32;
  EXPECT_THROW(bad.Check(), Error);
  EXPECT_THROW(RimModelConfig::Preset("huge"), Error);
  EXPECT_THROW(RimModelConfig::FromJson(nlohmann::json{{"retriever", 1}}), Error);
}

TEST(RimModel, PaperModelParameterCounts) {
  // The parts of the paper model besides the retriever (dino_salad is tested in vpr_model_test).
  const RimModelConfig paper = RimModelConfig::Paper();
  RimStudent student(paper.student);
  DedodeDetector detector(paper.detector);
  // The native-768 decoder of the paper and detector L's decoder + VGG19-BN encoder.
  EXPECT_EQ(student->DecoderParameters(), 5625249);
  EXPECT_EQ(CountParameters(*student->vgg()), 10592064);
  // Every detector_L tensor shape from the manifest, by name.
  const std::string path = test::ReferenceDir() + "/manifests/dedode_detector_L.json";
  if (!std::filesystem::exists(path)) GTEST_SKIP() << "no manifest " << path;
  std::ifstream in(path);
  nlohmann::json manifest = nlohmann::json::parse(in);
  weights::TensorMap state = weights::StateDict(*detector);
  ASSERT_EQ(state.size(), manifest.at("tensors").size());
  for (const auto& t : manifest["tensors"]) {
    const at::Tensor* ours = state.Find(t["key"].get<std::string>());
    ASSERT_NE(ours, nullptr) << t["key"];
    EXPECT_EQ(ours->sizes().vec(), t["shape"].get<std::vector<int64_t>>()) << t["key"];
  }
}

TEST(RimModel, SaveLoadRoundTrip) {
  const std::string dir = test::MakeTempDir("rim_model");
  RimModel model = TinyModel(11);
  const std::string path = dir + "/rim.safetensors";
  SaveRimModel(model, path);
  EXPECT_TRUE(IsRimModelFile(path));
  RimModel loaded = LoadRimModel(path);
  EXPECT_EQ(loaded->config().ToJson(), model->config().ToJson());
  c10::InferenceMode guard;
  const at::Tensor x = Images(1, 56, 56);
  RimOutput a = model->forward(x, 30), b = loaded->forward(x, 30);
  EXPECT_TRUE(torch::equal(a.global, b.global));
  EXPECT_TRUE(torch::equal(a.dense, b.dense));
  EXPECT_TRUE(torch::equal(a.keypoints, b.keypoints));
  EXPECT_TRUE(torch::equal(a.descriptors, b.descriptors));
  // A safetensors without our metadata is refused by name.
  weights::TensorMap some;
  some.Set("x", torch::zeros({2}));
  weights::WriteSafetensors(dir + "/other.safetensors", some);
  EXPECT_FALSE(IsRimModelFile(dir + "/other.safetensors"));
  EXPECT_THROW(LoadRimModel(dir + "/other.safetensors"), Error);
  std::filesystem::remove_all(dir);
}

// Parts saved as separate checkpoints (a retriever, a student with only its shapes, a detector)
// assemble into the same model; configs come from metadata or shapes.
TEST(RimModel, BuildFromParts) {
  const std::string dir = test::MakeTempDir("rim_parts");
  RimModel model = TinyModel(5);
  {
    weights::TensorMap r = weights::StateDict(*model->retriever());
    weights::WriteSafetensors(dir + "/retriever.safetensors", r,
                              {{"config", model->config().retriever.ToJson().dump()}});
    weights::TensorMap s = weights::StateDict(*model->student());
    weights::WriteSafetensors(dir + "/student.safetensors", s);  // no metadata: shapes
    weights::TensorMap d = weights::StateDict(*model->detector());
    weights::WriteSafetensors(dir + "/detector.safetensors", d);
  }
  RimModelSources sources;
  sources.retriever = dir + "/retriever.safetensors";
  sources.student = dir + "/student.safetensors";
  sources.detector = dir + "/detector.safetensors";
  sources.preset = "paper";  // ignored: every part has weights
  sources.seed = 99;
  RimModel built = BuildRimModel(sources);
  EXPECT_EQ(built->config().ToJson(), model->config().ToJson());
  c10::InferenceMode guard;
  const at::Tensor x = Images(1, 56, 56);
  RimOutput a = model->forward(x, 25), b = built->forward(x, 25);
  EXPECT_TRUE(torch::equal(a.global, b.global));
  EXPECT_TRUE(torch::equal(a.dense, b.dense));
  EXPECT_TRUE(torch::equal(a.scores, b.scores));
  // A RimModel file serves as the student or detector source too (prefix student./detector.).
  SaveRimModel(model, dir + "/rim.safetensors");
  sources.student = sources.detector = dir + "/rim.safetensors";
  RimModel again = BuildRimModel(sources);
  EXPECT_TRUE(torch::equal(again->forward(x, 25).dense, a.dense));
  // A detector file given as the student fails with the part's name.
  sources.student = dir + "/detector.safetensors";
  try {
    BuildRimModel(sources);
    ADD_FAILURE() << "expected rim::Error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("student"), std::string::npos) << e.what();
  }
  std::filesystem::remove_all(dir);
}

TEST(RimModel, InferOptionsFromShapes) {
  for (StudentBridge bridge :
       {StudentBridge::kNative768, StudentBridge::kMlpAdapter, StudentBridge::kConvAdapter}) {
    RimStudentOptions o;
    o.bridge = bridge;
    o.vgg_depth = 11;
    RimStudent s(o);
    weights::TensorMap state = weights::StateDict(*s);
    EXPECT_EQ(RimStudentOptionsToJson(InferRimStudentOptions(state)),
              RimStudentOptionsToJson(s->options()))
        << StudentBridgeName(bridge);
  }
  DedodeDetector detector(DedodeDetectorOptions{});
  weights::TensorMap state = weights::StateDict(*detector);
  EXPECT_EQ(DedodeDetectorOptionsToJson(InferDedodeDetectorOptions(state)),
            DedodeDetectorOptionsToJson(detector->options()));
}

TEST(Keypoints, NormalizedPixelRoundTrip) {
  // Pixel centres of a 4 x 2 image: x_n = (2 i + 1) / W - 1.
  at::Tensor grid = NormalizedPixelGrid(2, 4, torch::kFloat);
  at::Tensor px = NormalizedToPixel(grid, 4, 2);
  at::Tensor expected = torch::tensor({0.f, 0.f, 1.f, 0.f, 2.f, 0.f, 3.f, 0.f, 0.f, 1.f, 1.f, 1.f,
                                       2.f, 1.f, 3.f, 1.f})
                            .view({8, 2});
  EXPECT_LT(MaxAbs(px, expected), 1e-6);
  EXPECT_LT(MaxAbs(PixelToNormalized(px, 4, 2), grid), 1e-6);
  // The image corners (-0.5, -0.5) and (W - 0.5, H - 0.5) are -1 and 1.
  at::Tensor corners = torch::tensor({-0.5f, -0.5f, 3.5f, 1.5f}).view({2, 2});
  EXPECT_LT(
      MaxAbs(PixelToNormalized(corners, 4, 2), torch::tensor({-1.f, -1.f, 1.f, 1.f}).view({2, 2})),
      1e-6);
  // The camera convention (data/geo/camera.h) puts pixel centres at i + 0.5.
  at::Tensor cam = NormalizedToPixel(grid, 4, 2, PixelConvention::kCamera);
  EXPECT_LT(MaxAbs(cam, expected + 0.5), 1e-6);
  EXPECT_LT(MaxAbs(PixelToNormalized(cam, 4, 2, PixelConvention::kCamera), grid), 1e-6);
  EXPECT_THROW(NormalizedToPixel(torch::zeros({3}), 4, 2), Error);
}

}  // namespace
}  // namespace rim::nets
