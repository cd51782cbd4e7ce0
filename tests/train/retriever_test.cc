#include "train/retriever.h"

#include <gtest/gtest.h>
#include <torch/torch.h>

#include <filesystem>

#include "data/core/check.h"
#include "data/core/fs.h"
#include "infer/weights/state_dict.h"
#include "data/core/strings.h"
#include "tests/test_util.h"
#include "tests/train/retriever_fixtures.h"
#include "train/dropout.h"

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
    if (StartsWith(k, "aggregator.") && !StartsWith(k, "aggregator.token_features."))
      expected += p.value().numel();
  }
  EXPECT_EQ(ApplyFreezePolicy(model, paper), expected);
  FreezePolicy all{FreezeKind::kAll, 0};
  int64_t total = 0;
  for (const auto& p : model->parameters()) total += p.numel();
  EXPECT_EQ(ApplyFreezePolicy(model, all), total);
  FreezePolicy bad{FreezeKind::kLastBlocks, -1};
  EXPECT_THROW(ApplyFreezePolicy(model, bad), rim::Error);
  FreezePolicy too_many{FreezeKind::kLastBlocks, model->config().backbone.model.depth + 1};
  EXPECT_THROW(ApplyFreezePolicy(model, too_many), rim::Error);
}

// The paper's settings (Section 4.2) are the defaults of the options the commands start from.
TEST(Defaults, StagesUseThePapersSettings) {
  const Stage1Options s1;
  EXPECT_DOUBLE_EQ(s1.lr, 6e-5);
  EXPECT_EQ(s1.places_per_batch, 32);  // SALAD's batch counts places
  EXPECT_EQ(s1.images_per_place, 4);
  EXPECT_EQ(s1.images_per_batch(), 128);
  EXPECT_EQ(s1.batch, 0);  // images: not a Stage-1 option
  EXPECT_EQ(s1.epochs, 1);
  EXPECT_EQ(s1.height, 322);
  EXPECT_EQ(s1.width, 322);
  EXPECT_DOUBLE_EQ(s1.lambda_d, 0.5);
  EXPECT_DOUBLE_EQ(s1.ms_alpha, 1.0);
  EXPECT_DOUBLE_EQ(s1.ms_beta, 50.0);
  EXPECT_DOUBLE_EQ(s1.ms_base, 0.0);
  EXPECT_DOUBLE_EQ(s1.miner_epsilon, 0.1);
  EXPECT_EQ(s1.freeze.kind, FreezeKind::kPaper);
  const Stage2Options s2;
  EXPECT_DOUBLE_EQ(s2.lr, 7e-5);
  EXPECT_EQ(s2.batch, 16);
  EXPECT_DOUBLE_EQ(s2.margin, 0.3);
  EXPECT_EQ(s2.oversample, 10);
  EXPECT_EQ(s2.epochs, 1);
  // A Stage-1 batch in images is refused, naming the option to use.
  Stage1Options bad;
  bad.batch = 32;
  try {
    bad.Check();
    FAIL() << "batch accepted for Stage 1";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("places_per_batch"), std::string::npos) << e.what();
  }
  bad.batch = 0;
  bad.places_per_batch = 1;
  EXPECT_THROW(bad.Check(), Error);
}

// Eq. (3)'s self-distillation reference is the frozen starting model theta_0: at the first step
// the model is theta_0 (no dropout here), so the term's gradient is zero and lambda_d changes
// nothing; afterwards the model has moved away from theta_0, the term pulls it back and the trained
// weights differ. (Were the reference the current model, the term would vanish at every step.)
TEST(Stage1, SelfDistillationReferenceIsTheStartingModel) {
  std::string dir = test::MakeTempDir("stage1-theta0");
  auto places = test::MakeSyntheticPlaces(dir, 8, 3, 7);
  auto train = [&](double lambda_d, std::vector<std::vector<at::Tensor>>* grads) {
    // Without dropout, so that the training-mode descriptor at theta_0 is the reference's.
    nets::VprModelConfig c = nets::VprModelConfig::Tiny();
    c.aggregator.dropout = 0;
    torch::manual_seed(3);
    nets::VprModel model(c);
    Stage1Options o = TinyStage1("");
    o.epochs = 2;
    o.lr = 1e-2;
    o.lambda_d = lambda_d;
    o.on_gradients = [grads](int64_t, const std::vector<at::Tensor>& params) {
      std::vector<at::Tensor> g;
      for (const auto& p : params)
        g.push_back(p.grad().defined() ? p.grad().clone() : torch::zeros_like(p));
      grads->push_back(g);
    };
    TokenCache cache(model->backbone(), o.height, o.width, torch::kCPU, /*half=*/false);
    torch::manual_seed(3);
    TrainStage1(model, places, {}, o, &cache);
    return weights::StateDict(*model);
  };
  std::vector<std::vector<at::Tensor>> g0, g1;
  const weights::TensorMap w0 = train(0.0, &g0), w1 = train(5.0, &g1);
  ASSERT_EQ(g0.size(), 4u);
  ASSERT_EQ(g1.size(), g0.size());
  double first = 0, later = 0;
  for (size_t i = 0; i < g0[0].size(); ++i) {
    first = std::max(first, (g0[0][i] - g1[0][i]).abs().max().item<double>());
    later = std::max(later, (g0[1][i] - g1[1][i]).abs().max().item<double>());
  }
  EXPECT_LT(first, 1e-6);  // model == theta_0: no pull
  EXPECT_GT(later, 1e-5);  // model != theta_0: pulled back
  double diff = 0;
  for (const auto& [k, t] : w0.items())
    diff = std::max(diff, (t - w1.At(k)).abs().max().item<double>());
  EXPECT_GT(diff, 1e-5);  // lambda_d > 0 changes the trained weights
}

TEST(Stage1, AnotherAggregatorDropoutKeepsTheWeights) {
  nets::VprModel m = TinyModel();
  ASSERT_GT(m->config().aggregator.dropout, 0);
  const double p = m->config().aggregator.dropout;
  m->train();
  nets::VprModel d = WithAggregatorDropout(m, 0);
  EXPECT_EQ(d->config().aggregator.dropout, 0);
  EXPECT_EQ(m->config().aggregator.dropout, p);  // the start model is left as it was
  EXPECT_TRUE(d->is_training());
  torch::NoGradGuard ng;
  const at::Tensor x = torch::randn({2, 3, 56, 56});
  // Training mode: the start model drops out (two passes differ), the rebuilt one does not.
  EXPECT_FALSE(torch::allclose(m->forward(x), m->forward(x)));
  EXPECT_TRUE(at::equal(d->forward(x), d->forward(x)));
  // Evaluation: the same weights, the same descriptor.
  m->eval();
  d->eval();
  EXPECT_TRUE(at::equal(d->forward(x), m->forward(x)));
  EXPECT_NE(test::ErrorOf([&] {
              WithAggregatorDropout(m, 1.0);
            }).find("--dropout (the aggregator dropout) must be in [0, 1), got 1"),
            std::string::npos);
  // The start model's own dropout: nothing to rebuild.
  EXPECT_EQ(WithAggregatorDropout(m, p).get(), m.get());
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
    const bool trainable =
        StartsWith(k, "aggregator.") && !StartsWith(k, "aggregator.token_features.");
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
  o.places_per_batch = 6;  // one step over all places: the loss of the same batch, both ways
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
  o.places_per_batch = 6;
  TokenCache ca(a->backbone(), o.height, o.width, torch::kCPU, /*half=*/false);
  TokenCache cb(b->backbone(), o.height, o.width, torch::kCPU, /*half=*/false);
  torch::manual_seed(11);
  TrainReport ra = TrainStage1(a, places, {}, o, &ca);
  torch::manual_seed(11);
  o.precision = Precision::kBFloat16;
  TrainReport rb = TrainStage1(b, places, {}, o, &cb);
  EXPECT_GT(ra.final_loss, 0.0);
  EXPECT_NE(ra.final_loss, rb.final_loss);
  EXPECT_NEAR(ra.final_loss, rb.final_loss, 0.03 * ra.final_loss);
  int changed = 0;
  const weights::TensorMap after = weights::StateDict(*b);
  for (const auto& [k, t] : after.items()) {
    EXPECT_EQ(t.scalar_type(), before.At(k).scalar_type()) << k;  // parameters stay float32
    const bool trainable =
        StartsWith(k, "aggregator.") && !StartsWith(k, "aggregator.token_features.");
    if (trainable)
      changed += !at::equal(t, before.At(k));
    else
      EXPECT_TRUE(at::equal(t, before.At(k))) << k;
  }
  EXPECT_GT(changed, 0);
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

// Reproducibility (issue 29): the same request trained twice in one process, from another
// working folder, on a copy of the images under another path and after the thread pool ran other
// work at another width, gives bit-identical weights and checkpoint bytes. What may change the
// numbers is only the inputs, the seed, the thread count and the BLAS kernels the machine picks
// (scripts/world.sh pins those; docs/results.md "Reproducibility").
TEST(Stage1, SameRequestInAnotherFolderAndPoolStateGivesBitIdenticalWeights) {
  namespace fs = std::filesystem;
  const std::string dir = test::MakeTempDir("stage1repro");
  fs::create_directories(dir + "/images");
  fs::create_directories(dir + "/another/longer/folder");
  auto places_a = test::MakeSyntheticPlaces(dir + "/images", 6, 2, 7);
  fs::copy(dir + "/images", dir + "/another/longer/folder/images", fs::copy_options::recursive);
  std::vector<Place> places_b = places_a;
  for (auto& place : places_b)
    for (auto& image : place.images)
      image = dir + "/another/longer/folder/images/" + fs::path(image).filename().string();
  Stage1Options o = TinyStage1(dir + "/a");
  o.epochs = 2;
  const fs::path cwd = fs::current_path();
  nets::VprModel a = TinyModel();
  TrainStage1(a, places_a, {}, o, nullptr);

  const int threads = at::get_num_threads();
  at::set_num_threads(1);
  (void)torch::mm(torch::rand({64, 64}), torch::rand({64, 64})).sum().item<float>();
  at::set_num_threads(threads);
  (void)torch::mm(torch::rand({96, 80}), torch::rand({80, 48})).sum().item<float>();
  fs::create_directories(dir + "/cwd");
  fs::current_path(dir + "/cwd");
  o.out_dir = dir + "/b";
  nets::VprModel b = TinyModel();
  torch::manual_seed(12345);  // another generator state: the run's seed decides
  TrainStage1(b, places_b, {}, o, nullptr);
  fs::current_path(cwd);

  const weights::TensorMap sa = weights::StateDict(*a), sb = weights::StateDict(*b);
  for (const auto& [k, t] : sa.items()) EXPECT_TRUE(at::equal(t, sb.At(k))) << k << " differs";
  EXPECT_EQ(ReadFileToString(dir + "/a/stage1.safetensors"),
            ReadFileToString(dir + "/b/stage1.safetensors"))
      << "the final weights files differ";
}

// Mean triplet hinge max(0, d(a, p) - d(a, n) + margin) and mean gap d(a, n) - d(a, p) of the
// model's descriptors (Euclidean, as torch's TripletMarginLoss).
struct TripletStats {
  double loss = 0, gap = 0;
};
TripletStats MeasureTriplets(nets::VprModel& model, const std::vector<TripletImages>& triplets,
                             double margin, TokenCache* cache) {
  std::vector<std::string> a, p, n;
  for (const auto& t : triplets) {
    a.push_back(t.anchor);
    p.push_back(t.positive);
    n.push_back(t.negative);
  }
  const at::Tensor da = EncodeImages(model, a, 56, 56, 8, cache, false);
  const at::Tensor dp = EncodeImages(model, p, 56, 56, 8, cache, false);
  const at::Tensor dn = EncodeImages(model, n, 56, 56, 8, cache, false);
  const at::Tensor ap = (da - dp).pow(2).sum(1).sqrt(), an = (da - dn).pow(2).sum(1).sqrt();
  return {torch::clamp_min(ap - an + margin, 0).mean().item<double>(),
          (an - ap).mean().item<double>()};
}

// On a fixed tiny batch (4 triplets: two noisy images of a place, a neighbouring place's image),
// Stage 2 does what it is for: the triplet loss falls and the anchor-negative distance grows
// against the anchor-positive one. The margin is wide (1.0 on unit descriptors) so every triplet
// starts inside it.
TEST(Stage2, TripletTrainingSeparatesNegativesOnAFixedBatch) {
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
  o.epochs = 4;
  o.lr = 1e-3;
  o.margin = 1.0;
  o.height = o.width = 56;
  o.progress = false;
  o.seed = 5;
  TokenCache cache(model->backbone(), 56, 56, torch::kCPU);
  const TripletStats before = MeasureTriplets(model, triplets, o.margin, &cache);
  ASSERT_GT(before.loss, 0.1) << "the batch must start inside the margin";
  const TrainReport r = TrainStage2(model, triplets, {}, o, &cache);
  EXPECT_EQ(r.steps, 8);  // 4 triplets x 2 (oversampling) / batch 4, 4 epochs
  const TripletStats after = MeasureTriplets(model, triplets, o.margin, &cache);
  EXPECT_LT(after.loss, 0.8 * before.loss) << "before " << before.loss;
  EXPECT_GT(after.gap, before.gap + 0.05) << "before " << before.gap;
  EXPECT_NEAR(r.final_loss, after.loss, 0.5 * before.loss);  // the last step's loss, same batch
}

TEST(Stage2, RefusesNoTripletsAndANegativeMargin) {
  std::string dir = test::MakeTempDir("stage2check");
  auto places = test::MakeSyntheticPlaces(dir, 2, 2, 7);
  const std::vector<TripletImages> triplets = {
      {places[0].images[0], places[0].images[1], places[1].images[0]}};
  nets::VprModel model = TinyModel();
  Stage2Options o;
  o.height = o.width = 56;
  o.progress = false;
  TokenCache cache(model->backbone(), 56, 56, torch::kCPU);
  EXPECT_THROW(TrainStage2(model, {}, {}, o, &cache), rim::Error);
  o.margin = -1;
  EXPECT_THROW(TrainStage2(model, triplets, {}, o, &cache), rim::Error);
}

}  // namespace
}  // namespace rim::train
