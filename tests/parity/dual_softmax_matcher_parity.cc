// Parity of DeDoDe's DualSoftMaxMatcher.match (component dual_softmax_matcher): P from the
// reference formulation, matches from the fused matcher (which never forms the full P).
#include <torch/torch.h>

#include "infer/match/matchers.h"
#include "tests/parity/parity.h"

namespace {

rim::weights::TensorMap DualSoftmaxParity(const rim::parity::Case& c) {
  const auto& kw = c.config().at("match_kwargs");
  rim::match::DualSoftmaxOptions options;
  options.normalize = kw.value("normalize", false);
  options.inv_temperature = kw.value("inv_temp", 1.0);
  options.threshold = kw.value("threshold", 0.0);
  const at::Tensor& ka = c.Input("keypoints_A");
  const at::Tensor& da = c.Input("descriptions_A");
  const at::Tensor& kb = c.Input("keypoints_B");
  const at::Tensor& db = c.Input("descriptions_B");

  rim::weights::TensorMap out;
  out.Set("P", rim::match::DualSoftmaxProbabilities(da, db, options));
  rim::match::Matches m = rim::match::DualSoftmaxMatch(da, db, options);
  rim::match::MatchedKeypoints kp = rim::match::GatherMatchedKeypoints(ka, kb, m);
  out.Set("match_indices", m.indices);
  out.Set("matches_A", kp.matches_a);
  out.Set("matches_B", kp.matches_b);
  out.Set("batch_ids", kp.batch_ids);
  return out;
}

}  // namespace

RIM_REGISTER_PARITY(dual_softmax_matcher, DualSoftmaxParity);
