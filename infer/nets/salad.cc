#include "infer/nets/salad.h"

#include <ATen/record_function.h>

#include <ATen/CPUGeneratorImpl.h>
#include <ATen/Parallel.h>
#include <torch/torch.h>

#include <cmath>
#include <cstdint>
#include <mutex>
#include <nlohmann/json.hpp>

#include "data/core/check.h"

namespace rim::nets {

namespace F = torch::nn::functional;

void SaladConfig::Check() const {
  RIM_CHECK(num_channels > 0 && num_clusters > 0 && cluster_dim > 0 && token_dim > 0 &&
            hidden_dim > 0)
      << "SALAD widths must be positive (num_channels " << num_channels << ", num_clusters "
      << num_clusters << ", cluster_dim " << cluster_dim << ", token_dim " << token_dim
      << ", hidden_dim " << hidden_dim << ")";
  RIM_CHECK(dropout >= 0 && dropout < 1) << "SALAD dropout must be in [0, 1), got " << dropout;
  RIM_CHECK_GE(sinkhorn_iters, 0) << "SALAD sinkhorn_iters must be >= 0";
  RIM_CHECK(num_channels <= 16384 && num_clusters <= 4096 && cluster_dim <= 4096 &&
            token_dim <= 16384 && hidden_dim <= 16384 && sinkhorn_iters <= 10000)
      << "SALAD config out of range (num_channels " << num_channels << " <= 16384, num_clusters "
      << num_clusters << " <= 4096, cluster_dim " << cluster_dim << " <= 4096, token_dim "
      << token_dim << " <= 16384, hidden_dim " << hidden_dim << " <= 16384, sinkhorn_iters "
      << sinkhorn_iters << " <= 10000)";
}

SaladConfig SaladConfig::Paper(int num_channels) {
  SaladConfig c;
  c.num_channels = num_channels;
  return c;
}

SaladConfig SaladConfig::FromJson(const nlohmann::json& args) {
  RIM_CHECK(args.is_object()) << "SALAD config must be a JSON object, got " << args.dump();
  SaladConfig c;
  for (auto it = args.begin(); it != args.end(); ++it) {
    const std::string& k = it.key();
    const auto& v = it.value();
    if (k == "num_channels")
      c.num_channels = v.get<int>();
    else if (k == "num_clusters")
      c.num_clusters = v.get<int>();
    else if (k == "cluster_dim")
      c.cluster_dim = v.get<int>();
    else if (k == "token_dim")
      c.token_dim = v.get<int>();
    else if (k == "dropout")
      c.dropout = v.get<double>();
    else if (k == "hidden_dim")
      c.hidden_dim = v.get<int>();
    else if (k == "sinkhorn_iters")
      c.sinkhorn_iters = v.get<int>();
    else
      RIM_FAIL() << "unknown SALAD config key '" << k << "'";
  }
  c.Check();
  return c;
}

nlohmann::json SaladConfig::ToJson() const {
  return nlohmann::json{{"num_channels", num_channels},
                        {"num_clusters", num_clusters},
                        {"cluster_dim", cluster_dim},
                        {"token_dim", token_dim},
                        {"dropout", dropout},
                        {"hidden_dim", hidden_dim},
                        {"sinkhorn_iters", sinkhorn_iters}};
}

at::Tensor SinkhornLogMatchingProbs(const at::Tensor& scores, const at::Tensor& dust_bin,
                                    int iters) {
  RIM_CHECK_EQ(scores.dim(), 3) << "Sinkhorn scores must be (B, m, n), got " << scores.sizes();
  const int64_t b = scores.size(0), m = scores.size(1), n = scores.size(2);
  RIM_CHECK_GT(n, m) << "SALAD needs more local features than clusters (n " << n << " <= m " << m
                     << "): the dust bin's mass log(n - m) is undefined";
  const auto opts = scores.options();
  // Augmented score matrix: the dust-bin row holds the (learned) scalar.
  at::Tensor s = torch::cat({scores, dust_bin.to(opts).reshape({1, 1, 1}).expand({b, 1, n})}, 1);
  // norm = -log(n + m) as a float tensor; the dust bin's extra mass is added in that dtype.
  at::Tensor norm = -torch::tensor(std::log(static_cast<double>(n + m)), opts);
  at::Tensor log_a = norm.expand({m + 1}).contiguous();
  log_a[m] = log_a[m] + std::log(static_cast<double>(n - m));
  at::Tensor log_b = norm.expand({n}).contiguous();
  log_a = log_a.expand({b, -1});
  log_b = log_b.expand({b, -1});
  at::Tensor u = torch::zeros_like(log_a), v = torch::zeros_like(log_b);
  for (int i = 0; i < iters; ++i) {
    u = log_a - torch::logsumexp(s + v.unsqueeze(1), {2});
    v = log_b - torch::logsumexp(s + u.unsqueeze(2), {1});
  }
  return s + u.unsqueeze(2) + v.unsqueeze(1) - norm;
}

namespace {

// Fills m[begin, end) with `scale` or 0: element i is kept when a 32-bit hash of i (two rounds of
// the "lowbias32" integer finaliser, keyed by the two seed halves) falls below `threshold`. Built
// for AVX-512, AVX2 and baseline x86-64, picked at load time (32-bit multiplies vectorise).
#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__)
__attribute__((target_clones("avx512f", "avx2", "default")))
#endif
void FillDropoutMask(float* m, int64_t begin, int64_t end, uint32_t key_a, uint32_t key_b,
                     uint64_t threshold, float scale) {
  for (int64_t i = begin; i < end; ++i) {
    uint32_t x = static_cast<uint32_t>(i) * 0x9E3779B9u + key_a;
    x ^= x >> 16;
    x *= 0x7FEB352Du;
    x ^= x >> 15;
    x *= 0x846CA68Bu;
    x ^= x >> 16;
    x ^= key_b;
    x ^= x >> 16;
    x *= 0x7FEB352Du;
    x ^= x >> 15;
    x *= 0x846CA68Bu;
    x ^= x >> 16;
    m[i] = static_cast<uint64_t>(x) < threshold ? scale : 0.0f;
  }
}

}  // namespace

at::Tensor DropoutMask(at::IntArrayRef sizes, double p, const at::TensorOptions& options) {
  RIM_CHECK(p >= 0 && p < 1) << "dropout probability must be in [0, 1), got " << p;
  const double keep = 1.0 - p;
  const float scale = static_cast<float>(1.0 / keep);
  if (!options.device().is_cpu()) {
    return torch::empty(sizes, options).bernoulli_(keep).mul_(scale);
  }
  uint64_t seed = 0;
  {
    at::Generator gen = at::detail::getDefaultCPUGenerator();
    std::lock_guard<std::mutex> lock(gen.mutex());
    seed = gen.get<at::CPUGeneratorImpl>()->random64();
  }
  at::Tensor mask = torch::empty(sizes, options.dtype(torch::kFloat32));
  float* m = mask.data_ptr<float>();
  // An element is kept when its hash falls below keep * 2^32.
  const uint64_t threshold = static_cast<uint64_t>(std::ldexp(keep, 32));
  const auto key_a = static_cast<uint32_t>(seed), key_b = static_cast<uint32_t>(seed >> 32);
  at::parallel_for(0, mask.numel(), 1 << 16, [&](int64_t begin, int64_t end) {
    FillDropoutMask(m, begin, end, key_a, key_b, threshold, scale);
  });
  return options.dtype() == caffe2::TypeMeta::Make<float>() ? mask : mask.to(options.dtype());
}

at::Tensor AggregateMatmul(const at::Tensor& f, const at::Tensor& p) {
  RIM_CHECK(f.dim() == 3 && p.dim() == 3 && f.size(0) == p.size(0) && f.size(2) == p.size(2))
      << "aggregation needs f (B, l, N) and p (B, m, N), got " << f.sizes() << " and " << p.sizes();
  return at::bmm(f, p.transpose(1, 2));
}

at::Tensor AggregateMaterialised(const at::Tensor& f, const at::Tensor& p) {
  RIM_CHECK(f.dim() == 3 && p.dim() == 3 && f.size(0) == p.size(0) && f.size(2) == p.size(2))
      << "aggregation needs f (B, l, N) and p (B, m, N), got " << f.sizes() << " and " << p.sizes();
  const int64_t l = f.size(1), m = p.size(1);
  at::Tensor pr = p.unsqueeze(1).repeat({1, l, 1, 1});
  at::Tensor fr = f.unsqueeze(2).repeat({1, 1, m, 1});
  return (fr * pr).sum(-1);
}

SaladImpl::SaladImpl(const SaladConfig& config) : config_(config) {
  config_.Check();
  const SaladConfig& c = config_;
  auto conv1x1 = [](int in, int out) {
    return torch::nn::Conv2d(torch::nn::Conv2dOptions(in, out, 1));
  };
  auto dropout_slot = [&]() -> torch::nn::AnyModule {
    if (c.dropout > 0) return torch::nn::AnyModule(torch::nn::Dropout(c.dropout));
    return torch::nn::AnyModule(torch::nn::Identity());
  };
  // Own parameter first, as in the official state_dict (dust_bin precedes the submodules).
  dust_bin_ = register_parameter("dust_bin", torch::tensor(1.0f));
  token_features_ = register_module(
      "token_features",
      torch::nn::Sequential(torch::nn::Linear(c.num_channels, c.hidden_dim), torch::nn::ReLU(),
                            torch::nn::Linear(c.hidden_dim, c.token_dim)));
  cluster0_ = conv1x1(c.num_channels, c.hidden_dim);
  cluster3_ = conv1x1(c.hidden_dim, c.cluster_dim);
  torch::nn::Sequential cluster;
  cluster->push_back(cluster0_);
  cluster->push_back(dropout_slot());
  cluster->push_back(torch::nn::ReLU());
  cluster->push_back(cluster3_);
  cluster_features_ = register_module("cluster_features", cluster);
  score0_ = conv1x1(c.num_channels, c.hidden_dim);
  score3_ = conv1x1(c.hidden_dim, c.num_clusters);
  torch::nn::Sequential score;
  score->push_back(score0_);
  score->push_back(dropout_slot());
  score->push_back(torch::nn::ReLU());
  score->push_back(score3_);
  score_ = register_module("score", score);
}

at::Tensor SaladImpl::forward(const at::Tensor& features, const at::Tensor& token) {
  return Run(features, token, /*debug=*/false).descriptor;
}

SaladOutputs SaladImpl::ForwardWithDebug(const at::Tensor& features, const at::Tensor& token) {
  return Run(features, token, /*debug=*/true);
}

SaladOutputs SaladImpl::Run(const at::Tensor& features, const at::Tensor& token, bool debug) {
  RECORD_USER_SCOPE("rim::salad");
  const SaladConfig& c = config_;
  RIM_CHECK(features.dim() == 4 && features.size(1) == c.num_channels)
      << "SALAD features must be (B, " << c.num_channels << ", H, W), got " << features.sizes();
  RIM_CHECK(token.dim() == 2 && token.size(0) == features.size(0) &&
            token.size(1) == c.num_channels)
      << "SALAD token must be (B, " << c.num_channels << "), got " << token.sizes();
  const int64_t b = features.size(0), h = features.size(2), w = features.size(3);
  const int64_t hd = c.hidden_dim;

  // The two 1x1-conv MLPs share their input: one token-wise matrix product for both first
  // layers. x: (B, N, C) (a free view when the features come from the backbone's tokens).
  at::Tensor x = features.flatten(2).transpose(1, 2);
  at::Tensor w1 = torch::cat({cluster0_->weight.flatten(1), score0_->weight.flatten(1)}, 0);
  at::Tensor b1 = torch::cat({cluster0_->bias, score0_->bias}, 0);
  at::Tensor hidden = F::linear(x, w1, b1);  // (B, N, 2 * hidden)
  // Official order: Dropout then ReLU; the same values as ReLU then the (non-negative) mask.
  hidden = torch::relu(hidden);
  if (is_training() && c.dropout > 0) {
    hidden = hidden * DropoutMask(hidden.sizes(), c.dropout, hidden.options());
  }
  at::Tensor f = F::linear(hidden.slice(2, 0, hd), cluster3_->weight.flatten(1), cluster3_->bias);
  at::Tensor s = F::linear(hidden.slice(2, hd), score3_->weight.flatten(1), score3_->bias);
  at::Tensor scores = s.transpose(1, 2).contiguous();  // (B, m, N)
  at::Tensor t = token_features_->forward(token);

  at::Tensor log_p = SinkhornLogMatchingProbs(scores, dust_bin_, c.sinkhorn_iters);
  at::Tensor p = log_p.slice(1, 0, c.num_clusters).exp();    // dust bin dropped
  at::Tensor local = AggregateMatmul(f.transpose(1, 2), p);  // (B, l, m)
  local = F::normalize(local, F::NormalizeFuncOptions().p(2).dim(1)).flatten(1);
  at::Tensor desc =
      torch::cat({F::normalize(t, F::NormalizeFuncOptions().p(2).dim(-1)), local}, -1);

  SaladOutputs out;
  out.descriptor = F::normalize(desc, F::NormalizeFuncOptions().p(2).dim(-1));
  if (debug) {
    out.log_p = log_p;
    out.score = scores.reshape({b, c.num_clusters, h, w});
    out.cluster_features = f.transpose(1, 2).reshape({b, c.cluster_dim, h, w});
    out.token_features = t;
  }
  return out;
}

}  // namespace rim::nets
