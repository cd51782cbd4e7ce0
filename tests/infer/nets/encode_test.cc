#include <gtest/gtest.h>
#include <torch/torch.h>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include "data/core/check.h"
#include "infer/core/image.h"
#include "infer/nets/encode.h"
#include "infer/weights/safetensors.h"
#include "tests/test_util.h"

namespace rim::nets {
namespace {

std::string MakeImages(int n) {
  const std::string dir = test::MakeTempDir("encode");
  cv::RNG rng(7);
  for (int i = 0; i < n; ++i) {
    cv::Mat img(40 + 3 * i, 50, CV_8UC3);
    rng.fill(img, cv::RNG::UNIFORM, 0, 255);
    cv::imwrite(dir + "/img" + std::to_string(i) + ".png", img);
  }
  return dir;
}

TEST(Encode, TinyRandomModelWritesDescriptorsAndNames) {
  const std::string dir = MakeImages(3);
  EncodeOptions o;
  o.model = "tiny";
  o.images = dir;
  o.out = dir + "/out.safetensors";
  o.height = o.width = 56;
  o.batch = 2;
  o.progress = false;
  EncodeResult r = EncodeFolder(o);
  WriteDescriptors(o.out, r, o);
  const int dim = VprModelConfig::Tiny().aggregator.DescriptorDim();
  auto file = weights::ReadSafetensors(o.out);
  const at::Tensor& d = file.tensors.At("descriptors");
  ASSERT_EQ(d.sizes(), (std::vector<int64_t>{3, dim}));
  EXPECT_LT((d.norm(2, 1) - 1).abs().max().item<double>(), 1e-5);
  EXPECT_EQ(nlohmann::json::parse(file.metadata.at("images")),
            nlohmann::json({"img0.png", "img1.png", "img2.png"}));
  // Batching does not change the result: image 2 alone equals its row.
  VprModel model = BuildVprModel("", "tiny", 0);
  c10::InferenceMode g;
  at::Tensor single = model->forward(LoadNetworkImage(dir + "/img2.png", 56, 56).unsqueeze(0));
  EXPECT_TRUE(torch::allclose(single[0], d[2], 1e-5, 1e-5));
  // Our own checkpoints carry the config: saving and reloading the random model round-trips.
  weights::TensorMap state;
  for (const auto& p : model->named_parameters()) state.Set(p.key(), p.value());
  weights::WriteSafetensors(dir + "/tiny.safetensors", state,
                            {{"config", model->config().ToJson().dump()}});
  VprModel reloaded = BuildVprModel(dir + "/tiny.safetensors", "", 0);
  EXPECT_EQ(reloaded->config().ToJson(), model->config().ToJson());
  std::filesystem::remove_all(dir);
}

TEST(Encode, BadImageIsNamed) {
  const std::string dir = MakeImages(2);
  { std::ofstream(dir + "/zz_broken.jpg") << "garbage"; }
  EncodeOptions o;
  o.model = "tiny";
  o.images = dir;
  o.out = dir + "/out.safetensors";
  o.height = o.width = 28;
  o.progress = false;
  try {
    EncodeFolder(o);
    FAIL() << "no error";
  } catch (const rim::Error& e) {
    EXPECT_NE(std::string(e.what()).find("zz_broken.jpg"), std::string::npos) << e.what();
  }
  o.height = 30;
  EXPECT_THROW(EncodeFolder(o), rim::Error);
  std::filesystem::remove_all(dir);
}

}  // namespace
}  // namespace rim::nets
