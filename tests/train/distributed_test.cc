// Data parallel over c10d/Gloo on loopback: 2 ranks (threads of this process, each with its own
// process group, TCP store and model) must train the same parameters as 1 rank on the combined
// batch.
#include "train/distributed.h"

#include <arpa/inet.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <torch/torch.h>
#include <unistd.h>

#include <cstdlib>
#include <functional>
#include <thread>

#include "data/core/check.h"
#include "infer/weights/load.h"
#include "infer/weights/state_dict.h"
#include "tests/test_util.h"
#include "tests/train/retriever_fixtures.h"
#include "train/retriever.h"

namespace rim::train {
namespace {

int FreePort() {
  int fd = socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  addr.sin_port = 0;
  bind(fd, reinterpret_cast<sockaddr*>(&addr), sizeof(addr));
  socklen_t len = sizeof(addr);
  getsockname(fd, reinterpret_cast<sockaddr*>(&addr), &len);
  const int port = ntohs(addr.sin_port);
  close(fd);
  return port;
}

DistributedOptions Rank(int rank, int world, int port) {
  DistributedOptions o;
  o.rank = rank;
  o.world_size = world;
  o.master_port = port;
  o.timeout = std::chrono::seconds(60);
  return o;
}

// Runs fn(rank group) on `world` threads; rethrows the first failure.
void RunRanks(int world, const std::function<void(DataParallel&)>& fn) {
  const int port = FreePort();
  std::vector<std::thread> threads;
  std::vector<std::exception_ptr> errors(static_cast<size_t>(world));
  for (int r = 0; r < world; ++r) {
    threads.emplace_back([&, r] {
      try {
        DataParallel dp(Rank(r, world, port));
        fn(dp);
      } catch (...) {
        errors[size_t(r)] = std::current_exception();
      }
    });
  }
  for (auto& t : threads) t.join();
  for (auto& e : errors) {
    if (e) std::rethrow_exception(e);
  }
}

TEST(DataParallel, SharesCoverTheBatchInRankOrder) {
  DataParallel single;
  EXPECT_EQ(single.Share(7), std::make_pair(int64_t(0), int64_t(7)));
  // 7 items over 3 ranks: 3, 2, 2 (the first 7 % 3 ranks take one more).
  RunRanks(3, [](DataParallel& dp) {
    const auto s = dp.Share(7);
    const std::pair<int64_t, int64_t> expect[] = {{0, 3}, {3, 5}, {5, 7}};
    EXPECT_EQ(s, expect[dp.rank()]);
  });
}

TEST(DataParallel, GatheredLossGradientsSumToTheCombinedBatchGradient) {
  // Loss of the whole batch: sum_i (w . x_i)^2 / N over N = 5 rows split 3 / 2.
  torch::manual_seed(1);
  const at::Tensor x = torch::randn({5, 4}, torch::kFloat64);
  const at::Tensor w0 = torch::randn({4}, torch::kFloat64);
  at::Tensor w_full = w0.clone().set_requires_grad(true);
  (torch::matmul(x, w_full).pow(2).mean()).backward();
  std::vector<at::Tensor> grads(2), gathered(2);
  RunRanks(2, [&](DataParallel& dp) {
    const auto [b, e] = dp.Share(5);
    at::Tensor w = (dp.rank() == 0 ? w0.clone() : torch::zeros_like(w0)).set_requires_grad(true);
    dp.Broadcast({w});  // rank 1 gets rank 0's value
    at::Tensor y = dp.AllGather(torch::matmul(x.narrow(0, b, e - b), w));
    y.pow(2).mean().backward();
    dp.AllReduceGradients({w});
    grads[size_t(dp.rank())] = w.grad().clone();
    gathered[size_t(dp.rank())] = y.detach().clone();
    EXPECT_DOUBLE_EQ(dp.AllReduceSum(dp.rank() + 1.0), 3.0);
  });
  for (int r = 0; r < 2; ++r) {
    EXPECT_TRUE(torch::allclose(gathered[size_t(r)], torch::matmul(x, w0), 1e-12, 1e-12));
    EXPECT_TRUE(torch::allclose(grads[size_t(r)], w_full.grad(), 1e-12, 1e-12))
        << grads[size_t(r)] << w_full.grad();
  }
}

TEST(DataParallel, BadEnvironmentIsAClearError) {
  DistributedOptions o;
  o.world_size = 2;
  o.rank = 2;
  EXPECT_THROW(o.Check(), rim::Error);
  o.rank = 0;
  o.master_port = 70000;
  EXPECT_THROW(o.Check(), rim::Error);
  o.master_port = 29500;
  o.backend = "mpi";
  EXPECT_THROW(o.Check(), rim::Error);
  setenv("WORLD_SIZE", "two", 1);
  EXPECT_THROW(DistributedOptionsFromEnvironment(), rim::Error);
  setenv("WORLD_SIZE", "2", 1);
  unsetenv("RANK");
  EXPECT_THROW(DistributedOptionsFromEnvironment(), rim::Error);
  unsetenv("WORLD_SIZE");
  EXPECT_EQ(DistributedOptionsFromEnvironment().world_size, 1);
}

// Without SALAD's dropout: its masks come from each process's own generator, so with dropout the
// ranks (rightly) draw other masks than a single process would.
nets::VprModel TinyModel(uint64_t seed) {
  torch::manual_seed(seed);
  nets::VprModelConfig config = nets::VprModelConfig::Tiny();
  config.aggregator.dropout = 0;
  nets::VprModel m(config);
  m->eval();
  return m;
}

double MaxDifference(nets::VprModel& a, nets::VprModel& b) {
  const weights::TensorMap sa = weights::StateDict(*a), sb = weights::StateDict(*b);
  double worst = 0;
  for (const auto& [k, t] : sa.items()) {
    const double d = (t - *sb.Find(k)).abs().max().item<double>();
    worst = std::max(worst, d);
  }
  return worst;
}

double MaxChange(nets::VprModel& a, nets::VprModel& b) { return MaxDifference(a, b); }

// Fraction of parameter elements that differ by more than `tol`.
double FractionDiffering(nets::VprModel& a, nets::VprModel& b, double tol) {
  const weights::TensorMap sa = weights::StateDict(*a), sb = weights::StateDict(*b);
  double n = 0, bad = 0;
  for (const auto& [k, t] : sa.items()) {
    n += double(t.numel());
    bad += ((t - *sb.Find(k)).abs() > tol).sum().item<double>();
  }
  return bad / n;
}

// Records each step's gradients (the trainer's on_gradients hook).
struct GradientLog {
  std::vector<std::vector<at::Tensor>> steps;
  void Attach(TrainOptions& o) {
    o.on_gradients = [this](int64_t, const std::vector<at::Tensor>& params) {
      std::vector<at::Tensor> g;
      for (const auto& p : params) g.push_back(p.grad().detach().clone());
      steps.push_back(std::move(g));
    };
  }
};

// Gradients of the first step agree element-wise to 1e-5 of the largest gradient. Later steps
// are not compared exactly: AdamW divides by sqrt(v), so on parameters whose true gradient is
// zero (the key bias of attention, SALAD's score bias under Sinkhorn's shift invariance) float
// noise of either summation order becomes a full +-lr step.
void ExpectSameFirstGradients(const GradientLog& a, const GradientLog& b) {
  ASSERT_FALSE(a.steps.empty());
  ASSERT_EQ(a.steps.size(), b.steps.size());
  ASSERT_EQ(a.steps[0].size(), b.steps[0].size());
  double scale = 0;
  for (const auto& g : a.steps[0]) scale = std::max(scale, g.abs().max().item<double>());
  ASSERT_GT(scale, 0);
  for (size_t i = 0; i < a.steps[0].size(); ++i) {
    EXPECT_LT((a.steps[0][i] - b.steps[0][i]).abs().max().item<double>(), 1e-5 * scale)
        << "parameter " << i;
  }
}

TEST(DataParallel, TwoRanksTrainStage1LikeOneRankOnTheCombinedBatch) {
  const std::string dir = test::MakeTempDir("dp_stage1");
  const auto places = test::MakeSyntheticPlaces(dir, 8, 3, 11);
  Stage1Options o = test::TinyStage1Options();
  o.freeze.kind =
      FreezeKind::kLastBlocks;  // the backbone's last block trains too: gradients cross the ViT
  o.freeze.blocks = 1;
  nets::VprModel single = TinyModel(3), start = TinyModel(3);
  GradientLog single_log;
  Stage1Options so = o;
  single_log.Attach(so);
  TrainStage1(single, places, {}, so);
  ASSERT_GT(MaxChange(single, start), 1e-3);  // it trained

  std::vector<nets::VprModel> ranks = {TinyModel(3), TinyModel(4)};  // rank 1 starts elsewhere
  std::vector<GradientLog> logs(2);
  RunRanks(2, [&](DataParallel& dp) {
    Stage1Options ro = o;
    ro.parallel = &dp;
    logs[size_t(dp.rank())].Attach(ro);
    TrainStage1(ranks[size_t(dp.rank())], places, {}, ro);
  });
  for (int r = 0; r < 2; ++r) {
    ExpectSameFirstGradients(logs[size_t(r)], single_log);
    EXPECT_LT(FractionDiffering(ranks[size_t(r)], single, 1e-5), 0.01);
    EXPECT_LE(MaxDifference(ranks[size_t(r)], single), 2 * 2 * o.lr);  // steps x (+-lr)
  }
  EXPECT_EQ(MaxDifference(ranks[0], ranks[1]), 0.0);  // the ranks stay bit-identical
}

TEST(DataParallel, TwoRanksTrainStage2LikeOneRankEvenWithAShortLastBatch) {
  const std::string dir = test::MakeTempDir("dp_stage2");
  const auto places = test::MakeSyntheticPlaces(dir, 5, 2, 11);
  std::vector<TripletImages> triplets;
  for (int i = 0; i < 5; ++i) {
    triplets.push_back({places[size_t(i)].images[0], places[size_t(i)].images[1],
                        places[size_t((i + 1) % 5)].images[0]});
  }
  Stage2Options o;
  o.batch = 4;  // 5 triplets: batches of 4 and 1; rank 1 gets nothing of the second
  o.oversample = 1;
  o.height = o.width = 56;
  o.lr = 1e-3;
  o.progress = false;
  o.margin = 1.5;  // every triplet active, so the gradient is never trivially zero
  nets::VprModel single = TinyModel(3);
  TokenCache cache(single->backbone(), 56, 56, torch::kCPU);
  GradientLog single_log;
  Stage2Options so = o;
  single_log.Attach(so);
  TrainStage2(single, triplets, {}, so, &cache);
  std::vector<nets::VprModel> ranks = {TinyModel(3), TinyModel(3)};
  std::vector<GradientLog> logs(2);
  RunRanks(2, [&](DataParallel& dp) {
    Stage2Options ro = o;
    ro.parallel = &dp;
    logs[size_t(dp.rank())].Attach(ro);
    TokenCache c(ranks[size_t(dp.rank())]->backbone(), 56, 56, torch::kCPU);
    TrainStage2(ranks[size_t(dp.rank())], triplets, {}, ro, &c);
  });
  for (int r = 0; r < 2; ++r) {
    ASSERT_EQ(logs[size_t(r)].steps.size(), 2u);
    ExpectSameFirstGradients(logs[size_t(r)], single_log);
    EXPECT_LT(FractionDiffering(ranks[size_t(r)], single, 1e-5), 0.01);
    EXPECT_LE(MaxDifference(ranks[size_t(r)], single), 2 * 2 * o.lr);
  }
  EXPECT_EQ(MaxDifference(ranks[0], ranks[1]), 0.0);
}

}  // namespace
}  // namespace rim::train
