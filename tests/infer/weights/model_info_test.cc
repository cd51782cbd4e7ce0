#include "infer/weights/model_info.h"

#include <CLI/CLI.hpp>
#include <gtest/gtest.h>
#include <nlohmann/json.hpp>
#include <torch/script.h>
#include <torch/torch.h>

#include <filesystem>
#include <sstream>

#include "data/core/check.h"
#include "data/core/fs.h"
#include "infer/weights/commands.h"
#include "infer/weights/safetensors.h"
#include "tests/test_util.h"

namespace rim::weights {
namespace {

namespace fs = std::filesystem;

// The key set of a full-size official model, as meta tensors (shapes only, no memory).
struct Manifest {
  TensorMap tensors;
  nlohmann::json json;
};

bool LoadManifest(const std::string& name, Manifest* out) {
  const std::string path = test::ReferenceDir() + "/manifests/" + name + ".json";
  if (!fs::exists(path)) return false;
  out->json = nlohmann::json::parse(ReadFileToString(path));
  for (const auto& t : out->json.at("tensors")) {
    out->tensors.Set(t.at("key").get<std::string>(),
                     torch::empty(t.at("shape").get<std::vector<int64_t>>(), torch::kMeta));
  }
  return true;
}

std::string Joined(const std::vector<std::string>& v) {
  std::string s;
  for (const auto& x : v) s += x + " | ";
  return s;
}

TEST(IdentifyModels, FullSizeManifests) {
  const std::vector<std::pair<std::string, std::string>> expected = {
      {"dinov2_vitb14", "DINOv2 ViT-B/14 (12 blocks, width 768, 37x37 positional grid)"},
      {"dinov2_vitl14", "DINOv2 ViT-L/14 (24 blocks, width 1024, 37x37 positional grid)"},
      {"dino_salad",
       "SALAD dino_salad (DINOv2 ViT-B/14 + SALAD, 8448-d descriptor): backbone DINOv2 ViT-B/14 "
       "(12 blocks, width 768, 37x37 positional grid); SALAD aggregator (768 input channels, 64 "
       "clusters x 128 dims + 256-d token = 8448-d descriptor)"},
      {"dedode_detector_L",
       "DeDoDe detector L: VGG19-BN encoder, 4 decoder scales, 8 hidden blocks"},
      {"dedode_descriptor_B",
       "DeDoDe descriptor B (256-d descriptions): VGG19-BN encoder, 4 decoder scales, 5 hidden "
       "blocks"},
      {"dedode_descriptor_G",
       "DeDoDe descriptor G (256-d descriptions; its frozen DINOv2 ViT-L/14 is a separate file): "
       "VGG19-BN encoder + DINOv2, 5 decoder scales, 5 hidden blocks"},
      {"torchvision_vgg19", "torchvision VGG19"},
      {"torchvision_vgg19_bn", "torchvision VGG19-BN"},
  };
  int checked = 0;
  for (const auto& [name, want] : expected) {
    Manifest m;
    if (!LoadManifest(name, &m)) continue;
    EXPECT_EQ(Joined(IdentifyModels(m.tensors)), want + " | ") << name;
    // Counts per top-level module agree with the manifest's (parameters + buffers).
    const auto& by_top = m.json.at("param_count_by_top_level_submodule");
    const auto counts = CountByTopLevelModule(m.tensors);
    ASSERT_EQ(counts.size(), by_top.size()) << name;
    for (const auto& c : counts) {
      const auto& ref = by_top.at(c.name);
      EXPECT_EQ(c.elements,
                ref.at("parameters").get<int64_t>() + ref.at("buffer_elements").get<int64_t>())
          << name << " " << c.name;
      EXPECT_EQ(c.tensors, ref.at("parameter_tensors").get<int64_t>() +
                               ref.at("buffer_tensors").get<int64_t>())
          << name << " " << c.name;
    }
    ++checked;
  }
  if (checked == 0) GTEST_SKIP() << "no manifests under " << test::ReferenceDir();
  EXPECT_EQ(checked, int(expected.size()));
}

// The RIM student has G's key layout with a narrower top stage (native-768) or an adapter in
// front of it; inside a RimModel file it sits at "student.".
TEST(IdentifyModels, RimStudentIsNotDescriptorG) {
  Manifest g;
  if (!LoadManifest("dedode_descriptor_G", &g)) GTEST_SKIP() << "no manifest";
  TensorMap native;
  for (const auto& [k, t] : g.tensors.items()) {
    at::Tensor v = t;
    if (k == "decoder.layers.14.block1.0.weight") v = torch::empty({512, 768, 1, 1}, torch::kMeta);
    native.Set("student." + k, v);
  }
  EXPECT_EQ(
      Joined(IdentifyModels(native)),
      "RIM student decoder (256-d descriptions, native top stage, 768-d shared ViT tokens) at "
      "'student.': VGG19-BN encoder, 5 decoder scales, 5 hidden blocks | ");
  TensorMap conv = g.tensors;
  conv.Set("adapter.0.weight", torch::empty({1024, 768, 1, 1}, torch::kMeta));
  conv.Set("adapter.0.bias", torch::empty({1024}, torch::kMeta));
  EXPECT_EQ(Joined(IdentifyModels(conv)),
            "RIM student decoder (256-d descriptions, 1x1-conv adapter, 768-d shared ViT tokens): "
            "VGG19-BN encoder, 5 decoder scales, 5 hidden blocks | ");
}

// A DINOv2-like key set of the given size, built in code (for the sizes without a manifest).
TensorMap SyntheticVit(int64_t width, int64_t depth, bool swiglu, int64_t registers,
                       const std::string& prefix = "") {
  TensorMap m;
  auto add = [&](const std::string& k, std::vector<int64_t> shape) {
    m.Set(prefix + k, torch::empty(shape, torch::kMeta));
  };
  add("cls_token", {1, 1, width});
  add("pos_embed", {1, 1370, width});
  if (registers > 0) add("register_tokens", {1, registers, width});
  add("mask_token", {1, width});
  add("patch_embed.proj.weight", {width, 3, 14, 14});
  for (int64_t i = 0; i < depth; ++i) {
    const std::string b = "blocks." + std::to_string(i) + ".";
    add(b + "norm1.weight", {width});
    add(b + (swiglu ? "mlp.w12.weight" : "mlp.fc1.weight"), {4 * width, width});
  }
  add("norm.weight", {width});
  return m;
}

TEST(IdentifyModels, EveryDinoV2Size) {
  EXPECT_EQ(Joined(IdentifyModels(SyntheticVit(384, 12, false, 0))),
            "DINOv2 ViT-S/14 (12 blocks, width 384, 37x37 positional grid) | ");
  EXPECT_EQ(Joined(IdentifyModels(SyntheticVit(1536, 40, true, 0))),
            "DINOv2 ViT-g/14 (40 blocks, width 1536, 37x37 positional grid, SwiGLU MLP) | ");
  EXPECT_EQ(Joined(IdentifyModels(SyntheticVit(768, 12, false, 4, "state_dict.model."))),
            "DINOv2 ViT-B/14 (12 blocks, width 768, 37x37 positional grid, 4 register tokens) at "
            "'state_dict.model.' | ");
  EXPECT_EQ(Joined(IdentifyModels(SyntheticVit(192, 3, false, 0))),
            "DINOv2-style ViT/14, custom size (3 blocks, width 192, 37x37 positional grid) | ");
  TensorMap other;
  other.Set("fc.weight", torch::empty({3, 4}, torch::kMeta));
  EXPECT_TRUE(IdentifyModels(other).empty());
}

// `rim info` through the real CLI: output for a fixture, and a one-line error on a bad file.
std::string RunInfo(const std::vector<std::string>& args) {
  CLI::App app;
  GlobalOptions global;
  AddWeightsCommands(app, global);
  std::vector<std::string> rev(args.rbegin(), args.rend());
  std::ostringstream captured;
  auto* old = std::cout.rdbuf(captured.rdbuf());
  try {
    app.parse(rev);
  } catch (...) {
    std::cout.rdbuf(old);
    throw;
  }
  std::cout.rdbuf(old);
  return captured.str();
}

TEST(InfoCommand, DescribesAFixtureCheckpoint) {
  const std::string path = test::ReferenceDir() + "/cases/dino_salad_small/weights.pth";
  if (!fs::exists(path)) GTEST_SKIP() << "no fixture " << path;
  const std::string out = RunInfo({"info", path});
  EXPECT_NE(out.find("format:   PyTorch zip checkpoint"), std::string::npos) << out;
  EXPECT_NE(out.find("elements: 2238913"), std::string::npos) << out;
  EXPECT_NE(out.find("model:    SALAD VPR model: backbone DINOv2-style ViT/14"), std::string::npos)
      << out;
  EXPECT_NE(out.find("  backbone "), std::string::npos) << out;
  EXPECT_NE(out.find("  aggregator "), std::string::npos) << out;
  EXPECT_NE(out.find("aggregator.dust_bin"), std::string::npos) << out;
  const std::string summary = RunInfo({"info", "--summary", path});
  EXPECT_EQ(summary.find("aggregator.dust_bin"), std::string::npos) << summary;
}

// rim info reads TorchScript archives (what rim export writes) too: their metadata file and
// their parameters (issue 30: it refused the project's own export).
TEST(InfoCommand, DescribesATorchScriptArchive) {
  const std::string dir = test::MakeTempDir("info_ts");
  torch::jit::Module m("Tiny");
  m.register_parameter("weight", torch::ones({2, 3}), false);
  m.register_buffer("scale", torch::full({4}, 2.0));
  m.define("def forward(self, x):\n  return x * self.weight\n");
  const std::string path = dir + "/tiny.pt";
  m.save(path, {{"rim.json", "{\"model\": \"tiny\"}"}});
  const std::string out = RunInfo({"info", path});
  EXPECT_NE(out.find("format:   TorchScript archive"), std::string::npos) << out;
  EXPECT_NE(out.find("metadata: rim.json = {\"model\": \"tiny\"}"), std::string::npos) << out;
  EXPECT_NE(out.find("1 parameters (6 elements), buffers 4 elements"), std::string::npos) << out;
  EXPECT_NE(out.find("weight"), std::string::npos) << out;
  fs::remove_all(dir);
}

TEST(InfoCommand, BadFilesFailWithOneLine) {
  const std::string dir = test::MakeTempDir("info");
  const std::string bad = dir + "/bad.pth";
  WriteFileAtomic(bad, std::string("PK\x03\x04 garbage"));
  const std::string empty = dir + "/empty.safetensors";
  WriteFileAtomic(empty, std::string());
  for (const std::string& path : {bad, empty, dir + "/missing.pth", dir}) {
    try {
      RunInfo({"info", path});
      ADD_FAILURE() << "no error for " << path;
    } catch (const Error& e) {
      EXPECT_EQ(std::string(e.what()).find('\n'), std::string::npos) << e.what();
      EXPECT_NE(std::string(e.what()).find(path), std::string::npos) << e.what();
    }
  }
  fs::remove_all(dir);
}

}  // namespace
}  // namespace rim::weights
