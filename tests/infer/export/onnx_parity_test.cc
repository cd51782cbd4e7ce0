// The parity fixtures (../shared/reference, real shapes of the official modules) exported through
// the ONNX emitters and run in ONNX Runtime: a second check per component, against the official
// Python outputs with each case's own tolerance (|y - r| <= atol + rtol |r|).
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <optional>
#include <set>

#include "data/core/check.h"
#include "infer/export/onnx_rim.h"
#include "infer/weights/load.h"
#include "infer/weights/state_dict.h"
#include "tests/infer/export/ort_util.h"
#include "tests/parity/dedode_parity_util.h"
#include "tests/test_util.h"

namespace rim::deploy {
namespace {

namespace fs = std::filesystem;

struct ParityCase {
  std::string dir;
  nlohmann::json spec;
  weights::TensorMap io, weights;

  double Atol(const std::string& name) const {
    return spec.value("per_output_atol", nlohmann::json::object())
        .value(name, spec.value("atol", 1e-4));
  }
  double Rtol() const { return spec.value("rtol", 1e-4); }
};

// The case, or nullopt (the test skips) when the fixtures are not there.
std::optional<ParityCase> LoadCase(const std::string& name) {
  const std::string dir = test::ReferenceDir() + "/cases/" + name;
  if (!fs::exists(dir + "/case.json")) return std::nullopt;
  ParityCase c;
  c.dir = dir;
  std::ifstream f(dir + "/case.json");
  c.spec = nlohmann::json::parse(f);
  c.io = weights::ReadTensorFile(dir + "/io.safetensors").tensors;
  c.weights = weights::ReadTensorFile(dir + "/weights.pth").tensors;
  return c;
}

// Max of |y - r| - rtol |r| (<= atol passes), printed with the case's tolerance.
void ExpectWithin(const ParityCase& c, const std::string& name, const at::Tensor& ours,
                  const at::Tensor& ref_raw) {
  const at::Tensor ref = ref_raw.to(torch::kFloat);
  ASSERT_EQ(ours.sizes(), ref.sizes()) << name;
  const double atol = c.Atol(name), rtol = c.Rtol();
  const at::Tensor excess = (ours - ref).abs() - rtol * ref.abs();
  const double worst = excess.max().item<double>();
  std::printf("[onnx parity] %s %s: max |ORT - official| %.3g (atol %.3g, rtol %.3g)\n",
              fs::path(c.dir).filename().c_str(), name.c_str(), test::MaxAbs(ours, ref), atol,
              rtol);
  EXPECT_LE(worst, atol) << name;
}

nets::VprModelConfig DinoSaladConfig(const nlohmann::json& config) {
  const auto& args = config.at("model").at("args");
  nets::VprModelConfig m;
  if (config.contains("backbone_model")) {
    m.backbone.model = nets::DinoV2Config::FromJson(config.at("backbone_model").at("args"));
  } else {
    m.backbone.model = nets::DinoV2Config::Preset(args.at("backbone_arch").get<std::string>());
  }
  const auto& b = args.value("backbone_config", nlohmann::json::object());
  m.backbone.num_trainable_blocks = b.value("num_trainable_blocks", 2);
  m.backbone.norm_layer = b.value("norm_layer", false);
  m.aggregator = nets::SaladConfig::FromJson(args.value("agg_config", nlohmann::json::object()));
  return m;
}

#define LOAD_CASE_OR_SKIP(var, name)                                                          \
  SKIP_WITHOUT_ORT();                                                                         \
  auto var##_opt = LoadCase(name);                                                            \
  if (!var##_opt)                                                                             \
    GTEST_SKIP() << "parity fixture " << name << " not found under " << test::ReferenceDir(); \
  const ParityCase& var = *var##_opt

class OnnxParityTest : public ::testing::Test {
 protected:
  void SetUp() override { dir_ = test::MakeTempDir("rim_onnx_parity"); }
  void TearDown() override { fs::remove_all(dir_); }
  std::string dir_;
};

// dinov2_vit: cls and patch tokens of three images (square 322, non-square batch 2, native 518).
TEST_F(OnnxParityTest, DinoV2Vit) {
  LOAD_CASE_OR_SKIP(c, "dinov2_vit");
  nets::DinoVisionTransformer vit(
      nets::DinoV2Config::FromJson(c.spec.at("config").at("model").at("args")));
  weights::LoadStateDict(*vit, c.weights);
  vit->eval();
  for (const std::string input : {"image", "image2", "image3"}) {
    const at::Tensor x = c.io.At(input).to(torch::kFloat);
    const int64_t b = x.size(0), h = x.size(2), w = x.size(3), d = vit->config().embed_dim;
    const int64_t n = (h / 14) * (w / 14);
    OnnxGraph g("vit");
    const std::string t =
        EmitDinoV2(g, vit, g.Input("image", {b, 3, h, w}, OnnxType::kFloat), b, h, w, true);
    g.Output(g.Op("Gather", {t, g.IntScalar(0)}, {OnnxAttr::Int("axis", 1)}), "cls", {b, d},
             OnnxType::kFloat);
    g.Output(g.Op("Slice", {t, g.Ints({1}), g.Ints({1 + n}), g.Ints({1})}), "patches", {b, n, d},
             OnnxType::kFloat);
    g.Save(dir_ + "/vit.onnx", {}, "test", "");
    auto ort = test::RunOrt(dir_ + "/vit.onnx", {{"image", x}}, dir_);
    ExpectWithin(c, input + ".x_norm_clstoken", ort.at("cls"), c.io.At(input + ".x_norm_clstoken"));
    ExpectWithin(c, input + ".x_norm_patchtokens", ort.at("patches"),
                 c.io.At(input + ".x_norm_patchtokens"));
  }
}

// salad_aggregator: the 8448-d descriptor of given features and token (paper widths).
TEST_F(OnnxParityTest, SaladAggregator) {
  LOAD_CASE_OR_SKIP(c, "salad_aggregator");
  nets::Salad salad(nets::SaladConfig::FromJson(c.spec.at("config").at("model").at("args")));
  weights::LoadStateDict(*salad, c.weights);
  salad->eval();
  const at::Tensor f = c.io.At("features").to(torch::kFloat),
                   t = c.io.At("token").to(torch::kFloat);
  const int64_t b = f.size(0), ch = f.size(1), n = f.size(2) * f.size(3);
  OnnxGraph g("salad");
  const std::string feats = g.Input("features", f.sizes().vec(), OnnxType::kFloat);
  const std::string patches = g.Op("Transpose", {g.Op("Reshape", {feats, g.Ints({b, ch, n})})},
                                   {OnnxAttr::Ints("perm", {0, 2, 1})});
  g.Output(EmitSalad(g, salad, patches, g.Input("token", t.sizes().vec(), OnnxType::kFloat), b, n),
           "descriptor", {b, salad->config().DescriptorDim()}, OnnxType::kFloat);
  g.Save(dir_ + "/salad.onnx", {}, "test", "");
  auto ort = test::RunOrt(dir_ + "/salad.onnx", {{"features", f}, {"token", t}}, dir_);
  ExpectWithin(c, "descriptor", ort.at("descriptor"), c.io.At("descriptor"));
}

// dino_salad_small: the whole VPRModel (backbone wrapper + SALAD) at 322 x 322, batch 2.
TEST_F(OnnxParityTest, DinoSalad) {
  LOAD_CASE_OR_SKIP(c, "dino_salad_small");
  nets::VprModel model(DinoSaladConfig(c.spec.at("config")));
  weights::LoadStateDict(*model, c.weights);
  model->eval();
  const at::Tensor x = c.io.At("image").to(torch::kFloat);
  const int64_t b = x.size(0), h = x.size(2), w = x.size(3);
  nets::DinoV2Backbone backbone = model->backbone();
  nets::Salad salad = model->aggregator();
  const int64_t d = backbone->config().model.embed_dim;
  OnnxGraph g("dino_salad");
  const OnnxBackboneValues v =
      EmitBackbone(g, backbone, g.Input("image", {b, 3, h, w}, OnnxType::kFloat), b, h, w);
  g.Output(EmitSalad(g, salad, v.patches, v.token, b, (h / 14) * (w / 14)), "descriptor",
           {b, salad->config().DescriptorDim()}, OnnxType::kFloat);
  g.Output(v.features, "backbone_features", {b, d, h / 14, w / 14}, OnnxType::kFloat);
  g.Output(v.token, "backbone_token", {b, d}, OnnxType::kFloat);
  g.Save(dir_ + "/dino_salad.onnx", {}, "test", "");
  auto ort = test::RunOrt(dir_ + "/dino_salad.onnx", {{"image", x}}, dir_);
  for (const char* name : {"descriptor", "backbone_features", "backbone_token"}) {
    ExpectWithin(c, name, ort.at(name), c.io.At(name));
  }
}

// dedode_detector: logits, then the top-k keypoint set and confidences (ties may reorder).
TEST_F(OnnxParityTest, DedodeDetector) {
  LOAD_CASE_OR_SKIP(c, "dedode_detector");
  const auto& cfg = c.spec.at("config");
  nets::DedodeDetectorOptions o;
  o.vgg_depth = parity::DedodeVggDepth(cfg.at("encoder"));
  o.stages = parity::DedodeStages(cfg.at("decoder"));
  o.remove_borders =
      cfg.at("model").value("args", nlohmann::json::object()).value("remove_borders", false);
  nets::DedodeDetector detector(o);
  parity::LoadStrict(*detector, c.weights);
  detector->eval();
  const at::Tensor x = c.io.At("image").to(torch::kFloat);
  const int64_t b = x.size(0), h = x.size(2), w = x.size(3);
  const int64_t n = cfg.at("detect").at("num_keypoints");
  OnnxGraph g("detector");
  const std::string logits =
      EmitDetectorLogits(g, detector, g.Input("image", {b, 3, h, w}, OnnxType::kFloat), b, h, w);
  g.Output(logits, "keypoint_logits", {b, 1, h, w}, OnnxType::kFloat);
  const OnnxDetections d = EmitTopK(g, logits, b, h, w, n, o.remove_borders);
  g.Output(d.keypoints, "keypoints", {b, n, 2}, OnnxType::kFloat);
  g.Output(d.scores, "confidence", {b, n}, OnnxType::kFloat);
  g.Save(dir_ + "/detector.onnx", {}, "test", "");
  auto ort = test::RunOrt(dir_ + "/detector.onnx", {{"image", x}}, dir_);
  ExpectWithin(c, "keypoint_logits", ort.at("keypoint_logits"), c.io.At("keypoint_logits"));
  // The keypoint set is exact; confidences compared in descending order.
  const at::Tensor ref_kps = c.io.At("keypoints").to(torch::kFloat);
  for (int64_t i = 0; i < b; ++i) {
    auto key = [&](const at::Tensor& k) {
      std::set<std::pair<float, float>> s;
      const at::Tensor kc = k.contiguous();
      for (int64_t j = 0; j < kc.size(0); ++j)
        s.insert({kc[j][0].item<float>(), kc[j][1].item<float>()});
      return s;
    };
    const auto ours = key(ort.at("keypoints")[i]), ref = key(ref_kps[i]);
    std::vector<std::pair<float, float>> only;
    std::set_symmetric_difference(ours.begin(), ours.end(), ref.begin(), ref.end(),
                                  std::back_inserter(only));
    std::printf(
        "[onnx parity] dedode_detector keypoints: %zu of %ld differ from the official set\n",
        only.size(), static_cast<long>(n));
    EXPECT_TRUE(only.empty()) << only.size() << " keypoints differ";
  }
  ExpectWithin(c, "confidence", std::get<0>(ort.at("confidence").sort(-1, true)),
               std::get<0>(c.io.At("confidence").to(torch::kFloat).sort(-1, true)));
}

// dedode_descriptor_B / _G: the dense description grid and the descriptions sampled at given
// keypoints (G: its DINOv2-L-shaped ViT emitted too, its patch tokens feeding the "14" scale).
void DescriptorParity(const ParityCase& c, const std::string& dir) {
  const auto& cfg = c.spec.at("config");
  nets::DedodeDescriptorOptions o;
  o.vgg_depth = parity::DedodeVggDepth(cfg.at("encoder"));
  o.with_dinov2 = cfg.at("encoder").value("class", "") == "DeDoDe.encoder.VGG_DINOv2";
  o.stages = parity::DedodeStages(cfg.at("decoder"));
  o.descriptor_dim = cfg.at("decoder").at("args").value("num_prototypes", 256);
  if (o.with_dinov2) o.dinov2_dim = o.stages.front().refiner.in_dim;
  nets::DedodeDescriptor descriptor(o);
  parity::LoadStrict(*descriptor, c.weights);
  descriptor->eval();
  const at::Tensor x = c.io.At("image").to(torch::kFloat),
                   kps = c.io.At("keypoints").to(torch::kFloat);
  const int64_t b = x.size(0), h = x.size(2), w = x.size(3);
  OnnxGraph g("descriptor");
  const std::string image = g.Input("image", {b, 3, h, w}, OnnxType::kFloat);
  std::string tokens;
  if (o.with_dinov2) {
    nets::DinoVisionTransformer vit(
        nets::DinoV2Config::FromJson(cfg.at("frozen_dinov2").at("args")));
    nlohmann::json file = c.spec.at("extra_weights").at("dinov2_weights");
    if (file.is_array()) file = file.at(0);
    parity::LoadStrict(*vit,
                       weights::ReadTensorFile(c.dir + "/" + file.get<std::string>()).tensors);
    vit->eval();
    const int64_t d = vit->config().embed_dim, r = vit->config().num_register_tokens;
    const std::string t = EmitDinoV2(g, vit, image, b, h, w, true);
    const std::string patches =
        g.Op("Slice", {t, g.Ints({1 + r}), g.Ints({1 + r + (h / 14) * (w / 14)}), g.Ints({1})});
    tokens = g.Op("Reshape", {g.Op("Transpose", {patches}, {OnnxAttr::Ints("perm", {0, 2, 1})}),
                              g.Ints({b, d, h / 14, w / 14})});
  }
  const std::string dense = EmitDedodeDescriptor(g, descriptor, image, tokens, b, h, w);
  g.Output(dense, "description_grid", {b, o.descriptor_dim, h, w}, OnnxType::kFloat);
  g.Output(
      EmitSampleDescriptors(g, dense, g.Input("keypoints", kps.sizes().vec(), OnnxType::kFloat)),
      "descriptions", {b, kps.size(1), o.descriptor_dim}, OnnxType::kFloat);
  g.Save(dir + "/descriptor.onnx", {}, "test", "");
  auto ort = test::RunOrt(dir + "/descriptor.onnx", {{"image", x}, {"keypoints", kps}}, dir);
  ExpectWithin(c, "description_grid", ort.at("description_grid"), c.io.At("description_grid"));
  ExpectWithin(c, "descriptions", ort.at("descriptions"), c.io.At("descriptions"));
}

TEST_F(OnnxParityTest, DedodeDescriptorB) {
  LOAD_CASE_OR_SKIP(c, "dedode_descriptor_B");
  DescriptorParity(c, dir_);
}

TEST_F(OnnxParityTest, DedodeDescriptorG) {
  LOAD_CASE_OR_SKIP(c, "dedode_descriptor_G");
  DescriptorParity(c, dir_);
}

}  // namespace
}  // namespace rim::deploy
