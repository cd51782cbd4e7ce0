// The shipped foundation weights (weights/foundation, scripts/foundation): they load, each file's
// config metadata is the config of the model built from it, the recipe and git revision are
// recorded, and the models reproduce the outputs recorded with them on the fixed image. A copy
// with one weight changed must fail the check.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <filesystem>

#include "data/core/check.h"
#include "infer/nets/foundation.h"
#include "infer/weights/safetensors.h"
#include "tests/test_util.h"

namespace rim::nets {
namespace {
namespace fs = std::filesystem;

std::string Shipped() { return test::SourceDir() + "/weights/foundation"; }

TEST(Foundation, FingerprintImageIsFixed) {
  const at::Tensor a = FingerprintImage(112), b = FingerprintImage(112);
  ASSERT_EQ(a.sizes(), (std::vector<int64_t>{3, 112, 112}));
  EXPECT_TRUE(at::equal(a, b));
  EXPECT_GT(a.std().item<double>(), 0.3);  // structure, not a flat image
  EXPECT_THROW(FingerprintImage(100), Error);
}

TEST(Foundation, ShippedWeightsReproduceTheirFingerprint) {
  for (const char* f : {"retriever", "teacher_descriptor", "teacher_detector", "fingerprint"}) {
    ASSERT_TRUE(fs::exists(Shipped() + "/" + f + ".safetensors"))
        << "missing " << f << ".safetensors in " << Shipped();
  }
  const FingerprintCheck c = CheckFingerprint(Shipped());
  EXPECT_TRUE(c.ok) << c.message;
  // Shipped in float16 (within the ~40 MB budget).
  uintmax_t bytes = 0;
  for (const auto& e : fs::directory_iterator(Shipped())) bytes += fs::file_size(e.path());
  EXPECT_LT(bytes, 40u << 20);
  const weights::SafetensorsFile r = weights::ReadSafetensors(Shipped() + "/retriever.safetensors");
  bool half = false;
  for (const auto& [k, t] : r.tensors.items()) half = half || t.scalar_type() == at::kHalf;
  EXPECT_TRUE(half);
}

TEST(Foundation, AChangedWeightFailsTheCheck) {
  const std::string dir = test::MakeTempDir("foundation-changed");
  for (const auto& e : fs::directory_iterator(Shipped()))
    fs::copy_file(e.path(), dir + "/" + e.path().filename().string());
  weights::SafetensorsFile f = weights::ReadSafetensors(dir + "/retriever.safetensors");
  weights::TensorMap t;
  bool changed = false;
  for (const auto& [k, v] : f.tensors.items()) {
    if (!changed && v.is_floating_point() && v.dim() == 2 && v.numel() > 100) {
      t.Set(k, v * 1.5);
      changed = true;
    } else {
      t.Set(k, v);
    }
  }
  ASSERT_TRUE(changed);
  weights::WriteSafetensors(dir + "/retriever.safetensors", t, f.metadata);
  const FingerprintCheck c = CheckFingerprint(dir);
  EXPECT_FALSE(c.ok);
  EXPECT_NE(c.message.find("fingerprint differs"), std::string::npos) << c.message;
}

}  // namespace
}  // namespace rim::nets
