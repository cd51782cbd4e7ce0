// SALAD aggregator (Izquierdo & Civera, CVPR 2024), the global-descriptor head of the RIM
// retriever (paper Sec. 3.3): local features are softly assigned to 64 clusters plus a dust bin
// by an optimal-transport problem solved with 3 log-domain Sinkhorn iterations, aggregated per
// cluster, and concatenated with a projected global token into a 256 + 64 * 128 = 8448-d
// L2-normalised descriptor.
//
// Parameter names equal the official module (`dust_bin`, `token_features.{0,2}.*`,
// `cluster_features.{0,3}.*`, `score.{0,3}.*`; the odd indices are the Dropout/ReLU slots).
//
// The official forward materialises two B x 128 x 64 x N tensors and sums their product over N;
// here the aggregation is one batched matrix product (B, 128, N) @ (B, N, 64), which computes
// the same sums without the 4-D intermediates. AggregateMaterialised() keeps the official
// formulation as the reference for tests and benchmarks.
#pragma once

#include <torch/nn/module.h>
#include <torch/nn/modules/container/sequential.h>
#include <torch/nn/modules/conv.h>
#include <torch/nn/pimpl.h>

#include <nlohmann/json_fwd.hpp>

namespace rim::nets {

// Constructor arguments of models.aggregators.salad.SALAD (plus the hard-coded hidden width).
struct SaladConfig {
  int num_channels = 768;  // backbone width d
  int num_clusters = 64;   // clusters m
  int cluster_dim = 128;   // per-cluster width l
  int token_dim = 256;     // global token width g
  double dropout = 0.3;    // Dropout in the cluster/score MLPs (training only)
  int hidden_dim = 512;    // hidden width of the three MLPs (512 in the official code)
  int sinkhorn_iters = 3;  // log-domain Sinkhorn iterations (3 in the official forward)

  void Check() const;
  // token_dim + num_clusters * cluster_dim (8448 at the paper configuration).
  int DescriptorDim() const { return token_dim + num_clusters * cluster_dim; }

  // Paper configuration for a backbone of width `num_channels`.
  static SaladConfig Paper(int num_channels = 768);
  // Official kwargs (e.g. case.json config.model.args); unknown keys are an error.
  static SaladConfig FromJson(const nlohmann::json& args);
  nlohmann::json ToJson() const;
};

// log P of get_matching_probs(S, dust_bin, iters): S (B, m, n) is augmented with a dust-bin row
// equal to `dust_bin`; with norm = -log(n + m), log_a = norm for the m cluster rows and
// norm + log(n - m) for the dust bin, log_b = norm; `iters` Sinkhorn iterations from u = v = 0
// (u = log_a - logsumexp_j(S + v); v = log_b - logsumexp_i(S + u)); returns S + u + v - norm,
// shape (B, m + 1, n) including the dust-bin row. Requires n > m.
at::Tensor SinkhornLogMatchingProbs(const at::Tensor& scores, const at::Tensor& dust_bin,
                                    int iters);

// Per-cluster aggregation sum_n f[b, d, n] * p[b, k, n] -> (B, l, m).
// f: (B, l, N) cluster features; p: (B, m, N) assignment (dust bin dropped).
at::Tensor AggregateMatmul(const at::Tensor& f, const at::Tensor& p);
// The official formulation: f.unsqueeze(2).repeat(1,1,m,1) * p.unsqueeze(1).repeat(1,l,1,1),
// summed over N (materialises B x l x m x N twice).
at::Tensor AggregateMaterialised(const at::Tensor& f, const at::Tensor& p);

// Inverted-dropout mask of the given shape: each element independently `1 / (1 - p)` with
// probability 1 - p, else 0 (what nn.Dropout multiplies by in training). On the CPU the bits come
// from a counter-based hash of the element index keyed by one 64-bit seed drawn from the default
// generator (two rounds of a 32-bit integer finaliser; indices repeat after 2^32 elements),
// computed in parallel and vectorised: a fixed torch::manual_seed gives the same masks, a
// saved generator state resumes them, and it is ~20x faster than at::bernoulli_, whose CPU kernel
// draws serially and took half of a cached Stage-1 step. Other devices use bernoulli_.
at::Tensor DropoutMask(at::IntArrayRef sizes, double p, const at::TensorOptions& options);

// Everything the aggregator computes (debug outputs of the parity fixture).
struct SaladOutputs {
  at::Tensor descriptor;        // (B, token_dim + m * l), L2-normalised
  at::Tensor log_p;             // (B, m + 1, N) log matching probabilities incl. dust bin
  at::Tensor score;             // (B, m, H, W) score MLP output
  at::Tensor cluster_features;  // (B, l, H, W) cluster MLP output
  at::Tensor token_features;    // (B, g) token MLP output (before normalisation)
};

class SaladImpl : public torch::nn::Module {
 public:
  explicit SaladImpl(const SaladConfig& config);

  // features: (B, C, H, W) patch features; token: (B, C) global token. -> (B, DescriptorDim()).
  at::Tensor forward(const at::Tensor& features, const at::Tensor& token);
  SaladOutputs ForwardWithDebug(const at::Tensor& features, const at::Tensor& token);

  const SaladConfig& config() const { return config_; }
  at::Tensor dust_bin() const { return dust_bin_; }

 private:
  SaladOutputs Run(const at::Tensor& features, const at::Tensor& token, bool debug);

  SaladConfig config_;
  at::Tensor dust_bin_;
  torch::nn::Sequential token_features_{nullptr}, cluster_features_{nullptr}, score_{nullptr};
  // The 1x1 convolutions inside cluster_features_ (0, 3) and score_ (0, 3), applied as one
  // fused token-wise linear map.
  torch::nn::Conv2d cluster0_{nullptr}, cluster3_{nullptr}, score0_{nullptr}, score3_{nullptr};
};
TORCH_MODULE(Salad);

}  // namespace rim::nets
