// Parity of the metric losses with pytorch-metric-learning / torch.nn (values and gradients).
#include <torch/torch.h>

#include "losses/metric_losses.h"
#include "data/core/check.h"
#include "tests/parity/parity.h"

namespace {

using rim::parity::Case;
using rim::weights::TensorMap;

TensorMap MultiSimilarity(const Case& c) {
  const auto& loss_args = c.config().at("loss").at("args");
  const auto& miner_args = c.config().at("miner").at("args");
  rim::losses::MultiSimilarityOptions opt;
  opt.alpha = loss_args.at("alpha").get<double>();
  opt.beta = loss_args.at("beta").get<double>();
  opt.base = loss_args.at("base").get<double>();
  opt.miner_epsilon = miner_args.at("epsilon").get<double>();
  at::Tensor x = c.Input("embeddings").clone().requires_grad_(true);
  rim::losses::MinedPairs pairs;
  at::Tensor loss = rim::losses::MultiSimilarityLossWithMiner(x, c.Input("labels"), opt, &pairs);
  loss.backward();
  TensorMap out;
  out.Set("a1", pairs.a1);
  out.Set("p", pairs.p);
  out.Set("a2", pairs.a2);
  out.Set("n", pairs.n);
  out.Set("loss", loss.detach());
  out.Set("grad_embeddings", x.grad());
  return out;
}

TensorMap Triplet(const Case& c) {
  const auto& args = c.config().at("loss").at("args");
  RIM_CHECK(args.value("p", 2.0) == 2.0 && !args.value("swap", false) &&
            args.value("reduction", std::string("mean")) == "mean")
      << "triplet case " << c.name << ": only p=2, swap=false, reduction=mean are implemented";
  at::Tensor a = c.Input("anchor").clone().requires_grad_(true);
  at::Tensor p = c.Input("positive").clone().requires_grad_(true);
  at::Tensor n = c.Input("negative").clone().requires_grad_(true);
  at::Tensor loss = rim::losses::TripletMarginLoss(a, p, n, args.at("margin").get<double>(),
                                                   args.value("eps", 1e-6));
  loss.backward();
  TensorMap out;
  out.Set("loss", loss.detach());
  out.Set("grad_anchor", a.grad());
  out.Set("grad_positive", p.grad());
  out.Set("grad_negative", n.grad());
  return out;
}

}  // namespace

RIM_REGISTER_PARITY(multi_similarity_loss, MultiSimilarity);
RIM_REGISTER_PARITY(triplet_margin_loss, Triplet);
