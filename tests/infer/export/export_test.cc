#include "infer/export/exported_rim.h"

#include <gtest/gtest.h>
#include <torch/csrc/jit/serialization/import.h>
#include <torch/torch.h>

#include <filesystem>
#include <fstream>

#include "data/core/check.h"
#include "data/core/fs.h"
#include "tests/infer/nets/backbone_counter.h"
#include "tests/test_util.h"

namespace rim::deploy {
namespace {

using test::MaxAbs;

class ExportTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = test::MakeTempDir("rim_export");
    nets::RimModelSources sources;
    sources.preset = "tiny";
    sources.seed = 21;
    model_ = nets::BuildRimModel(sources);
  }
  void TearDown() override { std::filesystem::remove_all(dir_); }

  ExportOptions Options() const {
    ExportOptions o;
    o.height = 56;
    o.width = 70;
    o.batch = 2;
    o.num_keypoints = 40;
    return o;
  }
  at::Tensor Input(const ExportOptions& o, uint64_t seed) const {
    torch::manual_seed(seed);
    return torch::randn({o.batch, 3, o.height, o.width});
  }

  std::string dir_;
  nets::RimModel model_{nullptr};
};

// The archive loaded with plain torch::jit::load gives the C++ modules' outputs on a new input.
TEST_F(ExportTest, TorchJitLoadMatchesTheModules) {
  const ExportOptions o = Options();
  const std::string path = dir_ + "/rim.pt";
  ExportInfo info = ExportRimModel(model_, o, path);
  EXPECT_EQ(info.outputs,
            (std::vector<std::string>{"global", "dense", "keypoints", "scores", "descriptors"}));
  torch::jit::Module m = torch::jit::load(path);
  const at::Tensor x = Input(o, 5);
  c10::IValue result = m.forward({x});
  ASSERT_TRUE(result.isTuple());
  const std::vector<c10::IValue> v = result.toTupleRef().elements().vec();
  ASSERT_EQ(v.size(), 5u);
  torch::NoGradGuard no_grad;
  nets::RimOutput ref = model_->forward(x, o.num_keypoints);
  EXPECT_LT(MaxAbs(v[0].toTensor(), ref.global), 1e-5);
  EXPECT_LT(MaxAbs(v[1].toTensor(), ref.dense), 1e-5);
  EXPECT_TRUE(torch::equal(v[2].toTensor(), ref.keypoints));
  EXPECT_LT(MaxAbs(v[3].toTensor(), ref.scores), 1e-5 * ref.scores.abs().max().item<double>());
  EXPECT_LT(MaxAbs(v[4].toTensor(), ref.descriptors), 1e-5);
  // Frozen: the weights are constants, not parameters.
  EXPECT_EQ(m.parameters().size(), 0u);
  // The metadata attribute and the extra file agree.
  EXPECT_EQ(nlohmann::json::parse(m.attr("rim_metadata").toStringRef()), info.ToJson());
}

// The frozen graph still runs one DINOv2 forward per call (the shared token field).
TEST_F(ExportTest, ArchiveRunsTheBackboneOnce) {
  ExportOptions o = Options();
  o.batch = 1;
  const std::string path = dir_ + "/rim.pt";
  ExportRimModel(model_, o, path);
  ExportedRimModel exported(path);
  const at::Tensor x = Input(o, 4);
  test::BackboneCallCounter counter;
  exported.forward(x);
  EXPECT_EQ(counter.count(), 1);
}

TEST_F(ExportTest, LoaderReturnsRimOutputAndMetadata) {
  const ExportOptions o = Options();
  const std::string path = dir_ + "/rim.pt";
  ExportRimModel(model_, o, path);
  ExportedRimModel exported(path);
  const ExportInfo& info = exported.info();
  EXPECT_EQ(info.height, 56);
  EXPECT_EQ(info.width, 70);
  EXPECT_EQ(info.batch, 2);
  EXPECT_EQ(info.num_keypoints, 40);
  EXPECT_FLOAT_EQ(info.mean[0], 0.485f);
  EXPECT_FLOAT_EQ(info.std[2], 0.225f);
  EXPECT_EQ(nets::RimModelConfig::FromJson(info.model_config).ToJson(), model_->config().ToJson());
  const at::Tensor x = Input(o, 9);
  nets::RimOutput a = exported.forward(x);
  c10::InferenceMode guard;
  nets::RimOutput b = model_->forward(x, o.num_keypoints);
  EXPECT_LT(MaxAbs(a.global, b.global), 1e-5);
  EXPECT_LT(MaxAbs(a.dense, b.dense), 1e-5);
  EXPECT_TRUE(torch::equal(a.keypoints, b.keypoints));
  EXPECT_LT(MaxAbs(a.descriptors, b.descriptors), 1e-5);
  // Another size is refused with the export size in the message.
  try {
    exported.forward(torch::zeros({2, 3, 56, 56}));
    ADD_FAILURE() << "expected rim::Error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("(2, 3, 56, 70)"), std::string::npos) << e.what();
  }
}

TEST_F(ExportTest, GlobalAndDenseOnly) {
  ExportOptions o = Options();
  o.num_keypoints = 0;
  o.batch = 1;
  const std::string path = dir_ + "/rim_global.pt";
  ExportRimModel(model_, o, path);
  ExportedRimModel exported(path);
  EXPECT_EQ(exported.info().outputs, (std::vector<std::string>{"global", "dense"}));
  const at::Tensor x = Input(o, 2);
  nets::RimOutput a = exported.forward(x);
  EXPECT_FALSE(a.keypoints.defined());
  c10::InferenceMode guard;
  EXPECT_LT(MaxAbs(a.global, model_->forward(x, 0).global), 1e-5);
}

TEST_F(ExportTest, CorruptOrForeignArchivesFailClearly) {
  const ExportOptions o = Options();
  const std::string path = dir_ + "/rim.pt";
  ExportRimModel(model_, o, path);
  // Truncated archive.
  std::string bytes = ReadFileToString(path);
  WriteFileAtomic(dir_ + "/truncated.pt", bytes.substr(0, bytes.size() / 2));
  // Garbage.
  WriteFileAtomic(dir_ + "/garbage.pt", std::string(1000, 'x'));
  for (const std::string name : {"truncated.pt", "garbage.pt", "missing.pt"}) {
    try {
      ExportedRimModel m(dir_ + "/" + name);
      ADD_FAILURE() << name << ": expected rim::Error";
    } catch (const Error& e) {
      const std::string what = e.what();
      EXPECT_NE(what.find(name), std::string::npos) << what;
      EXPECT_EQ(what.find('\n'), std::string::npos) << "one-line message expected: " << what;
    }
  }
  // A valid TorchScript archive that is not a RIM export.
  torch::jit::Module plain(c10::QualifiedName("__torch__.Plain"));
  plain.register_attribute("training", c10::BoolType::get(), false);
  plain.save(dir_ + "/plain.pt");
  try {
    ExportedRimModel m(dir_ + "/plain.pt");
    ADD_FAILURE() << "expected rim::Error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("not a RIM export"), std::string::npos) << e.what();
  }
}

// An ONNX export handed to the LibTorch loader says what it is and where to run it.
TEST(ExportedRimModel, RefusesOnnxFilesByName) {
  const std::string dir = test::MakeTempDir("rim_export_onnx_name");
  WriteFileAtomic(dir + "/rim.onnx", std::string(16, '\0'));
  try {
    ExportedRimModel m(dir + "/rim.onnx");
    ADD_FAILURE() << "expected rim::Error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("is an ONNX export"), std::string::npos) << e.what();
  }
  std::filesystem::remove_all(dir);
}

TEST(ExportOptions, Check) {
  ExportOptions o;
  o.height = 50;
  EXPECT_THROW(o.Check(), Error);
  o = ExportOptions();
  o.batch = 0;
  EXPECT_THROW(o.Check(), Error);
  o = ExportOptions();
  o.num_keypoints = -1;
  EXPECT_THROW(o.Check(), Error);
}

}  // namespace
}  // namespace rim::deploy
