#include "infer/nets/rim_student.h"

#include <gtest/gtest.h>
#include <torch/torch.h>

#include <filesystem>

#include "data/core/check.h"
#include "tests/infer/nets/state_dict_order.h"
#include "tests/test_util.h"

namespace rim::nets {
namespace {

RimStudentOptions Bridge(StudentBridge b) {
  RimStudentOptions o;
  o.bridge = b;
  return o;
}

TEST(RimStudent, ParameterCounts) {
  RimStudent native(Bridge(StudentBridge::kNative768));
  RimStudent mlp(Bridge(StudentBridge::kMlpAdapter));
  RimStudent conv(Bridge(StudentBridge::kConvAdapter));
  // The paper's ~5.6 M-parameter native-768 decoder.
  EXPECT_EQ(native->DecoderParameters(), 5625249);
  EXPECT_EQ(native->AdapterParameters(), 0);
  // The adapters keep DeDoDe-G's decoder (8,219,297 parameters, manifest dedode_descriptor_G).
  EXPECT_EQ(mlp->DecoderParameters(), 8219297);
  EXPECT_EQ(mlp->AdapterParameters(), 768 * 1024 + 1024 + 1024 * 1024 + 1024);  // 1,837,056
  EXPECT_EQ(conv->DecoderParameters(), 8219297);
  EXPECT_EQ(conv->AdapterParameters(), 768 * 1024 + 1024);  // 787,456
  // The frozen VGG19-BN stream: the encoder.vgg count of the manifest.
  EXPECT_EQ(CountParameters(*native->vgg()), 10592064);
  // The full G layout at 768 input (no width reduction of the top stage) for comparison.
  RimStudentOptions g768;
  g768.stages = DedodeDescriptorGStages(768);
  EXPECT_EQ(RimStudent(g768)->DecoderParameters(), 8022689);
}

TEST(RimStudent, AdapterVariantsLoadTheGDecoderByName) {
  const std::string path = test::ReferenceDir() + "/manifests/dedode_descriptor_G.json";
  if (!std::filesystem::exists(path)) GTEST_SKIP() << "no manifest " << path;
  nlohmann::json manifest = test::ReadJson(path);
  for (StudentBridge b : {StudentBridge::kMlpAdapter, StudentBridge::kConvAdapter}) {
    std::vector<test::StateEntry> ours = test::StateDictOrder(*RimStudent(Bridge(b)));
    std::vector<test::StateEntry> kept;
    for (const auto& e : ours) {
      if (e.key.rfind("adapter.", 0) != 0) kept.push_back(e);
    }
    ASSERT_EQ(kept.size(), manifest.at("tensors").size());
    for (size_t i = 0; i < kept.size(); ++i) {
      EXPECT_EQ(kept[i].key, manifest["tensors"][i]["key"].get<std::string>());
      EXPECT_EQ(kept[i].shape, manifest["tensors"][i]["shape"].get<std::vector<int64_t>>());
    }
  }
}

// A 1x1 conv adapter set to the identity turns the student into DeDoDe-G's decoder on the same
// tokens: outputs agree with DedodeDescriptor::Decode.
TEST(RimStudent, IdentityConvAdapterReproducesDescriptorG) {
  torch::NoGradGuard no_grad;
  const int64_t dim = 96;
  RimStudentOptions o;
  o.bridge = StudentBridge::kConvAdapter;
  o.token_dim = dim;
  o.adapter_dim = dim;
  o.vgg_depth = 11;
  RimStudent student(o);
  DedodeDescriptorOptions go = DedodeDescriptorGOptions(dim);
  go.vgg_depth = 11;
  DedodeDescriptor g(go);
  auto gp = g->named_parameters();
  auto gb = g->named_buffers();
  for (auto& p : student->named_parameters()) {
    if (p.key() == "adapter.0.weight") {
      p.value().copy_(torch::eye(dim).view({dim, dim, 1, 1}));
    } else if (p.key() == "adapter.0.bias") {
      p.value().zero_();
    } else {
      p.value().copy_(gp[p.key()]);
    }
  }
  for (auto& b : student->named_buffers()) b.value().copy_(gb[b.key()]);
  student->eval();
  g->eval();
  at::Tensor image = torch::randn({1, 3, 42, 56});
  at::Tensor tokens = torch::randn({1, 12, dim});  // (B, N, C), 3 x 4 patches
  at::Tensor ours = student->forward(image, tokens);
  ASSERT_EQ(ours.sizes().vec(), (std::vector<int64_t>{1, 256, 42, 56}));
  at::Tensor ref = g->Decode(g->vgg()->forward(image), RimStudentImpl::TokenMap(tokens, 42, 56));
  EXPECT_TRUE(torch::allclose(ours, ref, 1e-4, 1e-5));
}

TEST(RimStudent, NativeForwardShapesAndErrors) {
  torch::NoGradGuard no_grad;
  RimStudentOptions o;
  o.vgg_depth = 11;
  RimStudent s(o);
  s->eval();
  at::Tensor image = torch::randn({2, 3, 28, 42});
  at::Tensor map = torch::randn({2, 768, 2, 3});
  EXPECT_EQ(s->forward(image, map).sizes().vec(), (std::vector<int64_t>{2, 256, 28, 42}));
  EXPECT_THROW(s->forward(image, torch::randn({2, 7, 768})), rim::Error);  // wrong patch count
  EXPECT_THROW(s->forward(torch::randn({2, 3, 30, 42}), map), rim::Error);
  RimStudentOptions bad;
  bad.bridge = StudentBridge::kMlpAdapter;
  bad.stages = RimStudentNativeStages(768);  // top stage 768 but the adapter gives 1024
  EXPECT_THROW(RimStudent{bad}, rim::Error);
  EXPECT_EQ(ParseStudentBridge("mlp"), StudentBridge::kMlpAdapter);
  EXPECT_THROW(ParseStudentBridge("linear"), rim::Error);
}

}  // namespace
}  // namespace rim::nets
