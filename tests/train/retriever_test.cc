#include "train/retriever.h"

#include <gtest/gtest.h>
#include <torch/torch.h>

#include <filesystem>

#include "data/core/check.h"
#include "infer/weights/state_dict.h"
#include "tests/test_util.h"
#include "tests/train/retriever_fixtures.h"

namespace rim::train {
namespace {

nets::VprModel TinyModel() {
  torch::manual_seed(3);
  nets::VprModel m(nets::VprModelConfig::Tiny());
  m->eval();
  return m;
}

Stage1Options TinyStage1(const std::string& out) {
  Stage1Options o = test::TinyStage1Options();
  o.out_dir = out;
  o.checkpoint_every = 1;
  return o;
}

TEST(Stage1, PaperPolicyTrainsOnlyClusterScoreAndDustBin) {
  nets::VprModel model = TinyModel();
  FreezePolicy paper;
  int64_t expected = 0;
  for (const auto& p : model->named_parameters()) {
    const std::string& k = p.key();
    if (k.rfind("aggregator.", 0) == 0 && k.rfind("aggregator.token_features.", 0) != 0) expected += p.value().numel();
  }
  EXPECT_EQ(ApplyFreezePolicy(model, paper), expected);
  FreezePolicy all{"all", 0};
  int64_t total = 0;
  for (const auto& p : model->parameters()) total += p.numel();
  EXPECT_EQ(ApplyFreezePolicy(model, all), total);
  FreezePolicy bad{"most", 0};
  EXPECT_THROW(ApplyFreezePolicy(model, bad), rim::Error);
}

TEST(Stage1, FrozenParametersBitIdenticalAndLossFalls) {
  std::string dir = test::MakeTempDir("stage1");
  auto places = test::MakeSyntheticPlaces(dir, 8, 3, 7);
  nets::VprModel model = TinyModel();
  weights::TensorMap before = weights::StateDict(*model);
  for (auto& [k, t] : before.items()) before.Set(k, t.clone());
  Stage1Options o = TinyStage1(dir + "/run");
  o.epochs = 4;
  TokenCache cache(model->backbone(), o.height, o.width, torch::kCPU, /*half=*/false);
  TrainReport r = TrainStage1(model, places, {}, o, &cache);
  EXPECT_EQ(r.steps, 8);  // 8 places / 4 per batch x 4 epochs
  int changed = 0;
  const weights::TensorMap after = weights::StateDict(*model);
  for (const auto& [k, t] : after.items()) {
    const bool trainable = k.rfind("aggregator.", 0) == 0 && k.rfind("aggregator.token_features.", 0) != 0;
    if (trainable) {
      changed += !at::equal(t, before.At(k));
    } else {
      EXPECT_TRUE(at::equal(t, before.At(k))) << k << " changed but is frozen";
    }
  }
  EXPECT_GT(changed, 0);
  EXPECT_TRUE(std::filesystem::exists(r.checkpoint));
  EXPECT_EQ(cache.size(), 24u);
  // The saved model loads back with the same descriptors.
  nets::VprModel back = LoadModel(r.checkpoint);
  at::Tensor x = torch::randn({1, 3, 56, 56});
  torch::NoGradGuard ng;
  model->eval();
  EXPECT_TRUE(torch::allclose(back->forward(x), model->forward(x), 1e-6, 1e-6));
}

TEST(Stage1, CachedTokensGiveTheSameTrainingAsRecomputing) {
  std::string dir = test::MakeTempDir("stage1cache");
  auto places = test::MakeSyntheticPlaces(dir, 6, 2, 7);
  nets::VprModel a = TinyModel(), b = TinyModel();
  Stage1Options o = TinyStage1("");
  o.batch = 12;  // one step over all places: the loss of the same batch, both ways
  o.lr = 1e-6;
  TokenCache cache(a->backbone(), o.height, o.width, torch::kCPU, /*half=*/false);
  torch::manual_seed(11);
  TrainReport ra = TrainStage1(a, places, {}, o, &cache);
  torch::manual_seed(11);
  o.cache_tokens = false;
  TrainReport rb = TrainStage1(b, places, {}, o, nullptr);
  EXPECT_EQ(ra.steps, 1);
  EXPECT_GT(ra.final_loss, 0.0);
  EXPECT_NEAR(ra.final_loss, rb.final_loss, 1e-5 * rb.final_loss);
  EXPECT_EQ(cache.size(), 12u);
}

// bf16 autocast: the same batch's loss up to bfloat16 rounding (the descriptors and the loss are
// float32), the trainable parameters move, the frozen ones stay bit-identical.
TEST(Stage1, Bfloat16TrainingMatchesFloat32Loss) {
  std::string dir = test::MakeTempDir("stage1bf16");
  auto places = test::MakeSyntheticPlaces(dir, 6, 2, 7);
  nets::VprModel a = TinyModel(), b = TinyModel();
  weights::TensorMap before = weights::StateDict(*b);
  for (auto& [k, t] : before.items()) before.Set(k, t.clone());
  Stage1Options o = TinyStage1("");
  o.batch = 12;
  TokenCache ca(a->backbone(), o.height, o.width, torch::kCPU, /*half=*/false);
  TokenCache cb(b->backbone(), o.height, o.width, torch::kCPU, /*half=*/false);
  torch::manual_seed(11);
  TrainReport ra = TrainStage1(a, places, {}, o, &ca);
  torch::manual_seed(11);
  o.precision = "bf16";
  TrainReport rb = TrainStage1(b, places, {}, o, &cb);
  EXPECT_GT(ra.final_loss, 0.0);
  EXPECT_NE(ra.final_loss, rb.final_loss);
  EXPECT_NEAR(ra.final_loss, rb.final_loss, 0.03 * ra.final_loss);
  int changed = 0;
  const weights::TensorMap after = weights::StateDict(*b);
  for (const auto& [k, t] : after.items()) {
    EXPECT_EQ(t.scalar_type(), before.At(k).scalar_type()) << k;  // parameters stay float32
    const bool trainable = k.rfind("aggregator.", 0) == 0 && k.rfind("aggregator.token_features.", 0) != 0;
    if (trainable) changed += !at::equal(t, before.At(k));
    else EXPECT_TRUE(at::equal(t, before.At(k))) << k;
  }
  EXPECT_GT(changed, 0);
  o.precision = "fp16";
  EXPECT_THROW(TrainStage1(b, places, {}, o, &cb), rim::Error);
}

TEST(Stage1, KilledRunResumesToTheSameWeights) {
  std::string dir = test::MakeTempDir("stage1resume");
  auto places = test::MakeSyntheticPlaces(dir, 8, 3, 7);
  Stage1Options o = TinyStage1(dir + "/full");
  o.epochs = 2;
  nets::VprModel full = TinyModel();
  torch::manual_seed(21);
  TrainStage1(full, places, {}, o, nullptr);

  o.out_dir = dir + "/killed";
  o.max_steps = 2;  // "killed" after two steps
  nets::VprModel first = TinyModel();
  torch::manual_seed(21);
  TrainStage1(first, places, {}, o, nullptr);
  o.max_steps = 0;
  nets::VprModel resumed = TinyModel();  // a fresh process: new model, checkpoint restores
  torch::manual_seed(999);
  TrainReport r = TrainStage1(resumed, places, {}, o, nullptr);
  EXPECT_EQ(r.resumed_from, 2);
  const weights::TensorMap sf = weights::StateDict(*full), sr = weights::StateDict(*resumed);
  for (const auto& [k, t] : sf.items()) {
    EXPECT_TRUE(at::equal(t, sr.At(k))) << k << " differs after resume";
  }
}

// LibTorch seeds its default generator at random per process; dropout must follow the run's
// seed instead: whatever the generator's state before, the same seed gives the same weights, and
// another seed other ones.
TEST(Stage1, SameSeedGivesTheSameWeightsWhateverTheGeneratorState) {
  std::string dir = test::MakeTempDir("stage1seed");
  auto places = test::MakeSyntheticPlaces(dir, 6, 2, 7);
  Stage1Options o = TinyStage1("");
  o.epochs = 2;
  auto train = [&](uint64_t generator_seed, uint64_t seed) {
    nets::VprModel m = TinyModel();
    torch::manual_seed(generator_seed);
    o.seed = seed;
    TrainStage1(m, places, {}, o, nullptr);
    return weights::StateDict(*m);
  };
  const weights::TensorMap a = train(1, 5), b = train(2, 5), c = train(1, 6);
  int differ = 0;
  for (const auto& [k, t] : a.items()) {
    EXPECT_TRUE(at::equal(t, b.At(k))) << k << " depends on the generator's state";
    differ += !at::equal(t, c.At(k));
  }
  EXPECT_GT(differ, 0);
}

TEST(Stage2, TripletTrainingRunsAndChecksInput) {
  std::string dir = test::MakeTempDir("stage2");
  auto places = test::MakeSyntheticPlaces(dir, 4, 2, 7);
  std::vector<TripletImages> triplets;
  for (int i = 0; i < 4; ++i) {
    triplets.push_back({places[i].images[0], places[i].images[1], places[(i + 1) % 4].images[0]});
  }
  nets::VprModel model = TinyModel();
  Stage2Options o;
  o.batch = 4;
  o.oversample = 2;
  o.height = o.width = 56;
  o.progress = false;
  TokenCache cache(model->backbone(), 56, 56, torch::kCPU);
  TrainReport r = TrainStage2(model, triplets, {}, o, &cache);
  EXPECT_EQ(r.steps, 2);
  EXPECT_TRUE(std::isfinite(r.final_loss));
  EXPECT_THROW(TrainStage2(model, {}, {}, o, &cache), rim::Error);
  o.margin = -1;
  EXPECT_THROW(TrainStage2(model, triplets, {}, o, &cache), rim::Error);
}

}  // namespace
}  // namespace rim::train
