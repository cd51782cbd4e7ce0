// Parity of the SALAD aggregator (component salad_aggregator) with models.aggregators.salad.SALAD.
// Inputs (in case.json order): patch features (B, C, H, W) and the global token (B, C).
// Outputs: descriptor, sinkhorn_p (exp of the log matching probabilities incl. the dust-bin row),
// score, cluster_features, token_features.
#include <torch/torch.h>

#include "infer/nets/salad.h"
#include "infer/weights/state_dict.h"
#include "tests/parity/parity.h"

namespace {

rim::weights::TensorMap ComputeSalad(const rim::parity::Case& c) {
  rim::nets::Salad salad(rim::nets::SaladConfig::FromJson(c.config().at("model").at("args")));
  rim::weights::LoadStateDict(*salad, c.weights);
  salad->eval();
  const auto& inputs = c.spec.at("inputs");
  rim::nets::SaladOutputs r = salad->ForwardWithDebug(c.Input(inputs.at(0).get<std::string>()),
                                                      c.Input(inputs.at(1).get<std::string>()));
  rim::weights::TensorMap out;
  out.Set("descriptor", r.descriptor);
  out.Set("sinkhorn_p", r.log_p.exp());
  out.Set("score", r.score);
  out.Set("cluster_features", r.cluster_features);
  out.Set("token_features", r.token_features);
  return out;
}

}  // namespace

RIM_REGISTER_PARITY(salad_aggregator, ComputeSalad);
