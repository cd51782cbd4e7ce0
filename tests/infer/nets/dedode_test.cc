#include "infer/nets/dedode.h"

#include <gtest/gtest.h>
#include <torch/torch.h>

#include <filesystem>

#include "data/core/check.h"
#include "infer/nets/vgg.h"
#include "tests/infer/nets/state_dict_order.h"
#include "data/core/strings.h"
#include "tests/test_util.h"

namespace rim::nets {
namespace {

using torch::indexing::Slice;

std::string ManifestPath(const std::string& name) {
  return test::ReferenceDir() + "/manifests/" + name + ".json";
}

// Key set, order and shapes of a module's state_dict equal the manifest of the official model;
// the parameter count equals num_parameters.
void ExpectMatchesManifest(const torch::nn::Module& module, const std::string& name) {
  const std::string path = ManifestPath(name);
  if (!std::filesystem::exists(path)) GTEST_SKIP() << "no manifest " << path;
  nlohmann::json manifest = test::ReadJson(path);
  std::vector<test::StateEntry> ours = test::StateDictOrder(module);
  const auto& tensors = manifest.at("tensors");
  ASSERT_EQ(ours.size(), tensors.size()) << name;
  int64_t params = 0;
  for (size_t i = 0; i < ours.size(); ++i) {
    ASSERT_EQ(ours[i].key, tensors[i].at("key").get<std::string>()) << name << " entry " << i;
    EXPECT_EQ(ours[i].shape, tensors[i].at("shape").get<std::vector<int64_t>>()) << ours[i].key;
    EXPECT_EQ(ours[i].parameter, tensors[i].at("kind").get<std::string>() == "parameter")
        << ours[i].key;
    if (ours[i].parameter) {
      int64_t n = 1;
      for (int64_t s : ours[i].shape) n *= s;
      params += n;
    }
  }
  EXPECT_EQ(params, manifest.at("num_parameters").get<int64_t>()) << name;
}

TEST(VggManifest, TorchvisionVgg19) {
  VggOptions o;
  o.depth = 19;
  o.batch_norm = false;
  o.num_pools = 5;
  o.classifier = true;
  ExpectMatchesManifest(*VggFeatures(o), "torchvision_vgg19");
}

TEST(VggManifest, TorchvisionVgg19Bn) {
  VggOptions o;
  o.num_pools = 5;
  o.classifier = true;
  ExpectMatchesManifest(*VggFeatures(o), "torchvision_vgg19_bn");
}

TEST(DedodeManifest, DetectorL) { ExpectMatchesManifest(*DedodeDetector(), "dedode_detector_L"); }

TEST(DedodeManifest, DescriptorB) {
  ExpectMatchesManifest(*DedodeDescriptor(DedodeDescriptorBOptions()), "dedode_descriptor_B");
}

TEST(DedodeManifest, DescriptorG) {
  // The frozen ViT-L is not part of the state_dict, exactly as in dedode_descriptor_G.pth.
  ExpectMatchesManifest(*DedodeDescriptor(DedodeDescriptorGOptions(1024)), "dedode_descriptor_G");
}

TEST(Vgg, TorchvisionLayerIndices) {
  // MaxPool2d positions of torchvision's features: the stream keeps layers up to the 4th pool.
  struct Expect {
    int depth;
    bool bn;
    int64_t layers;         // DeDoDe's features[:N]
    std::string last_conv;  // key of the last conv kept
  };
  for (const Expect& e :
       {Expect{19, true, 40, "layers.36.weight"}, Expect{11, true, 22, "layers.18.weight"},
        Expect{13, true, 28, "layers.24.weight"}, Expect{19, false, 28, "layers.25.weight"},
        Expect{16, true, 34, "layers.30.weight"}}) {
    VggOptions o;
    o.depth = e.depth;
    o.batch_norm = e.bn;
    o.container = "layers";
    VggFeatures vgg(o);
    auto params = vgg->named_parameters();
    EXPECT_TRUE(params.contains(e.last_conv)) << e.depth << (e.bn ? "-bn" : "");
    EXPECT_EQ(vgg->children().size(), 1u);
    EXPECT_EQ(vgg->named_children()[0].value()->children().size(), size_t(e.layers))
        << e.depth << (e.bn ? "-bn" : "");
  }
}

TEST(Vgg, ReturnsTheInputOfEveryPool) {
  VggOptions o;
  o.depth = 11;
  VggFeatures vgg(o);
  vgg->eval();
  torch::NoGradGuard no_grad;
  at::Tensor image = torch::randn({2, 3, 37, 50});
  auto feats = vgg->forward(image);
  ASSERT_EQ(feats.size(), 4u);
  std::vector<std::vector<int64_t>> shapes = {
      {2, 64, 37, 50}, {2, 128, 18, 25}, {2, 256, 9, 12}, {2, 512, 4, 6}};
  for (size_t i = 0; i < 4; ++i) EXPECT_EQ(feats[i].sizes().vec(), shapes[i]);
  // Each map is ReLU output (non-negative); stride 2's first conv sees max_pool(stride 1).
  for (const auto& f : feats) EXPECT_GE(f.min().item<float>(), 0.0f);
  EXPECT_EQ(vgg->out_channels(), (std::vector<int64_t>{64, 128, 256, 512}));
}

TEST(Vgg, FoldedBatchNormMatchesUnfolded) {
  VggOptions o;
  o.depth = 11;
  VggFeatures vgg(o);
  {
    torch::NoGradGuard no_grad;
    for (auto& b : vgg->named_buffers()) {
      if (b.key().find("running_mean") != std::string::npos) b.value().normal_(0, 0.1);
      if (b.key().find("running_var") != std::string::npos) b.value().uniform_(0.5, 2.0);
    }
    for (auto& p : vgg->named_parameters()) {
      if (p.value().dim() == 1 && p.key().find("weight") != std::string::npos)
        p.value().uniform_(0.5, 1.5);
    }
  }
  vgg->eval();
  torch::NoGradGuard no_grad;
  at::Tensor image = torch::randn({1, 3, 32, 40});
  auto ref = vgg->forward(image);
  vgg->FoldBatchNorm();
  auto got = vgg->forward(image);
  for (size_t i = 0; i < ref.size(); ++i) {
    EXPECT_TRUE(torch::allclose(got[i], ref[i], 1e-4, 1e-4)) << "stride map " << i;
  }
}

TEST(Vgg, ClassifierShape) {
  VggOptions o;
  o.depth = 11;
  o.num_pools = 5;
  o.classifier = true;
  o.num_classes = 10;
  VggFeatures vgg(o);
  vgg->eval();
  torch::NoGradGuard no_grad;
  EXPECT_EQ(vgg->Classify(torch::randn({1, 3, 64, 64})).sizes().vec(),
            (std::vector<int64_t>{1, 10}));
  EXPECT_EQ(vgg->forward(torch::randn({1, 3, 64, 64})).size(), 5u);
}

TEST(Vgg, RejectsBadConfig) {
  VggOptions o;
  o.depth = 12;
  EXPECT_THROW(VggFeatures{o}, rim::Error);
  VggOptions p;
  p.classifier = true;  // needs 5 pools
  EXPECT_THROW(VggFeatures{p}, rim::Error);
}

TEST(ConvRefiner, OfficialKeyNamesAndShapes) {
  ConvRefinerOptions o{128, 64, 2, true, 5, 8, true};
  ConvRefiner r(o);
  auto p = r->named_parameters();
  EXPECT_EQ(p["block1.0.weight"].sizes().vec(), (std::vector<int64_t>{64, 128, 1, 1}));
  EXPECT_EQ(p["block1.3.weight"].sizes().vec(), (std::vector<int64_t>{64, 64, 1, 1}));
  EXPECT_EQ(p["hidden_blocks.7.0.weight"].sizes().vec(), (std::vector<int64_t>{64, 1, 5, 5}));
  EXPECT_EQ(p["out_conv.weight"].sizes().vec(), (std::vector<int64_t>{2, 64, 1, 1}));
  EXPECT_TRUE(r->named_buffers().contains("hidden_blocks.0.1.num_batches_tracked"));
}

TEST(ConvRefiner, ResidualIsAveragedBy1Point4) {
  // With zero hidden blocks' output (last 1x1 conv zeroed) the residual gives x0 / 1.4.
  ConvRefinerOptions o{4, 4, 4, true, 5, 1, true};
  ConvRefiner r(o);
  r->eval();
  torch::NoGradGuard no_grad;
  auto p = r->named_parameters();
  p["hidden_blocks.0.3.weight"].zero_();
  p["hidden_blocks.0.3.bias"].zero_();
  p["out_conv.weight"].copy_(torch::eye(4).view({4, 4, 1, 1}));
  p["out_conv.bias"].zero_();
  at::Tensor x = torch::randn({1, 4, 6, 7});
  ConvRefinerOptions o2 = o;
  o2.hidden_blocks = 0;
  o2.residual = false;
  ConvRefiner r0(o2);
  r0->eval();
  for (auto& q : r0->named_parameters()) q.value().copy_(p[q.key()]);
  for (auto& q : r0->named_buffers()) q.value().copy_(r->named_buffers()[q.key()]);
  EXPECT_TRUE(torch::allclose(r->forward(x), r0->forward(x) / 1.4, 1e-5, 1e-6));
}

TEST(Dedode, NormalizedPixelGrid) {
  at::Tensor g = NormalizedPixelGrid(2, 4, torch::kFloat);
  at::Tensor expect = torch::tensor({{-0.75f, -0.5f},
                                     {-0.25f, -0.5f},
                                     {0.25f, -0.5f},
                                     {0.75f, -0.5f},
                                     {-0.75f, 0.5f},
                                     {-0.25f, 0.5f},
                                     {0.25f, 0.5f},
                                     {0.75f, 0.5f}});
  EXPECT_TRUE(torch::allclose(g, expect, 0, 1e-7));
}

TEST(Dedode, CoverageWeightingOfAUniformMap) {
  // Uniform p: away from the border the density is 1e4 (p + 1e-6) (sum w)^2.
  const int64_t h = 80, w = 90;
  at::Tensor p = torch::full({1, h, w}, 1.0 / (h * w));
  Detections d = SampleKeypointsTopK(p, 10);
  const double pv = 1.0 / (h * w);
  double s = 0;
  for (int i = 0; i < 51; ++i) {
    double t = -2 + 4.0 * i / 50;
    s += std::exp(-t * t);
  }
  double expect = pv / std::sqrt(1e4 * (pv + 1e-6) * s * s + 1e-8);
  EXPECT_NEAR(d.scoremap[0][40][45].item<double>(), expect, expect * 1e-5);
  // Zero padding lowers the density at the border: the corners score highest.
  EXPECT_GT(d.scoremap[0][0][0].item<double>(), 1.9 * expect);
  std::set<int64_t> corners = {0, w - 1, (h - 1) * w, h * w - 1};
  for (int k = 0; k < 4; ++k) EXPECT_TRUE(corners.count(d.indices[0][k].item<int64_t>()));
}

TEST(Dedode, TopKKeypointsAreThePeaks) {
  const int64_t h = 60, w = 64;
  at::Tensor logits = torch::full({1, 1, h, w}, -5.0);
  logits.index_put_({0, 0, 10, 20}, 5.0);
  logits.index_put_({0, 0, 40, 50}, 4.0);
  DedodeDetector det;  // detector L layout; only DetectFromLogits is used
  Detections d = det->DetectFromLogits(logits, 2);
  EXPECT_EQ(d.indices[0][0].item<int64_t>(), 10 * w + 20);
  EXPECT_EQ(d.indices[0][1].item<int64_t>(), 40 * w + 50);
  EXPECT_NEAR(d.keypoints[0][0][0].item<float>(), -1 + (2 * 20 + 1.0) / w, 1e-6);
  EXPECT_NEAR(d.keypoints[0][0][1].item<float>(), -1 + (2 * 10 + 1.0) / h, 1e-6);
  // keypoint_p is the image-wide softmax: it sums to one.
  EXPECT_NEAR(d.keypoint_p.sum().item<double>(), 1.0, 1e-5);
  EXPECT_TRUE(torch::allclose(d.confidence[0], d.scoremap.flatten().index({d.indices[0]})));
}

TEST(Dedode, DescribeSamplesPixelCentresExactly) {
  at::Tensor dense = torch::randn({2, 8, 5, 7});
  at::Tensor grid = NormalizedPixelGrid(5, 7, torch::kFloat);
  at::Tensor idx = torch::tensor({0, 13, 34, 20}, torch::kLong);
  at::Tensor kps = grid.index({idx}).unsqueeze(0).expand({2, 4, 2}).contiguous();
  at::Tensor desc = SampleDescriptors(dense, kps);
  ASSERT_EQ(desc.sizes().vec(), (std::vector<int64_t>{2, 4, 8}));
  at::Tensor flat = dense.flatten(2);  // (B, C, H*W)
  for (int k = 0; k < 4; ++k) {
    EXPECT_TRUE(
        torch::allclose(desc.select(1, k), flat.select(2, idx[k].item<int64_t>()), 1e-5, 1e-6));
  }
  // Half-way between two horizontal neighbours: their mean.
  at::Tensor mid = (grid[0] + grid[1]).div(2).view({1, 1, 2}).expand({2, 1, 2}).contiguous();
  EXPECT_TRUE(torch::allclose(SampleDescriptors(dense, mid).select(1, 0),
                              (flat.select(2, 0) + flat.select(2, 1)) / 2, 1e-5, 1e-6));
}

TEST(Dedode, DetectorAndDescriptorShapes) {
  torch::NoGradGuard no_grad;
  DedodeDetectorOptions od;
  od.vgg_depth = 11;
  DedodeDetector det(od);
  det->eval();
  at::Tensor image = torch::randn({1, 3, 40, 56});
  Detections d = det->Detect(image, 100);
  EXPECT_EQ(d.keypoints.sizes().vec(), (std::vector<int64_t>{1, 100, 2}));
  EXPECT_TRUE((d.keypoints.abs() < 1).all().item<bool>());
  EXPECT_TRUE((d.confidence.slice(1, 0, 99) >= d.confidence.slice(1, 1, 100)).all().item<bool>());
  DedodeDescriptorOptions ob = DedodeDescriptorBOptions();
  ob.vgg_depth = 11;
  DedodeDescriptor desc(ob);
  desc->eval();
  at::Tensor grid = desc->forward(image);
  EXPECT_EQ(grid.sizes().vec(), (std::vector<int64_t>{1, 256, 40, 56}));
  EXPECT_EQ(desc->Describe(image, d.keypoints).sizes().vec(), (std::vector<int64_t>{1, 100, 256}));
}

TEST(Dedode, InferenceLayoutIsTheReferenceToRoundingAndOnlyInInference) {
  DedodeDescriptorOptions ob = DedodeDescriptorBOptions();
  ob.vgg_depth = 11;
  torch::manual_seed(3);
  DedodeDescriptor desc(ob);
  {
    // BatchNorm statistics away from (0, 1), so folding them is exercised.
    torch::NoGradGuard no_grad;
    for (auto& b : desc->named_buffers()) {
      if (b.key().find("running_mean") != std::string::npos) b.value().normal_(0, 0.1);
      if (b.key().find("running_var") != std::string::npos) b.value().uniform_(0.5, 2.0);
    }
  }
  desc->eval();
  const at::Tensor image = torch::randn({1, 3, 40, 56});
  const auto inference = [&] {
    torch::NoGradGuard no_grad;
    return desc->forward(image);
  };
  const at::Tensor ref = inference();
  ASSERT_FALSE(ref.is_contiguous(at::MemoryFormat::ChannelsLast));
  UseInferenceLayout(*desc);
  const at::Tensor got = inference();
  EXPECT_TRUE(got.is_contiguous(at::MemoryFormat::ChannelsLast));
  EXPECT_TRUE(torch::allclose(got, ref, 1e-4, 1e-5))
      << "max |diff| " << (got - ref).abs().max().item<double>();
  // A pass with autograd (training, its validations under grad) keeps the reference layout
  // bit for bit, and switching the layout off restores it.
  const at::Tensor with_grad = desc->forward(image);
  EXPECT_FALSE(with_grad.is_contiguous(at::MemoryFormat::ChannelsLast));
  EXPECT_TRUE(torch::equal(with_grad.detach(), ref));
  UseInferenceLayout(*desc, false);
  EXPECT_TRUE(torch::equal(inference(), ref));
}

TEST(Dedode, DescriptorGUsesTheAttachedViT) {
  torch::NoGradGuard no_grad;
  DinoV2Config vc = DinoV2Config::Tiny();
  DinoVisionTransformer vit(vc);
  InitDinoV2Weights(vit);
  vit->eval();
  DedodeDescriptorOptions og = DedodeDescriptorGOptions(vc.embed_dim);
  og.vgg_depth = 11;
  DedodeDescriptor g(og);
  g->eval();
  at::Tensor image = torch::randn({1, 3, 42, 56});
  EXPECT_THROW(g->forward(image), rim::Error);  // no ViT attached yet
  AttachDinov2(g, vit);
  at::Tensor tokens = g->PatchTokens(image);
  EXPECT_EQ(tokens.sizes().vec(), (std::vector<int64_t>{1, vc.embed_dim, 3, 4}));
  at::Tensor patch = vit->ForwardFeatures(image).x_norm_patchtokens;  // (1, 12, D)
  EXPECT_TRUE(torch::allclose(tokens.flatten(2).transpose(1, 2), patch));
  EXPECT_EQ(g->forward(image).sizes().vec(), (std::vector<int64_t>{1, 256, 42, 56}));
  // The ViT's parameters are not part of G's state_dict.
  for (const auto& p : g->named_parameters())
    EXPECT_EQ(StartsWith(p.key(), "encoder.vgg.") || StartsWith(p.key(), "decoder."), true)
        << p.key();
  EXPECT_THROW(g->forward(torch::randn({1, 3, 40, 56})), rim::Error);  // not a multiple of 14
}

}  // namespace
}  // namespace rim::nets
