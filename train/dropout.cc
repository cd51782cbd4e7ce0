#include "train/dropout.h"

#include "data/core/check.h"
#include "infer/weights/state_dict.h"

namespace rim::train {

nets::VprModel WithAggregatorDropout(const nets::VprModel& model, double p) {
  RIM_CHECK(p >= 0 && p < 1) << "the aggregator dropout must be in [0, 1), got " << p;
  nets::VprModelConfig config = model->config();
  config.aggregator.dropout = p;
  nets::VprModel with(config);
  weights::LoadStateDict(*with, weights::StateDict(*model));
  if (!model->is_training()) with->eval();
  return with;
}

}  // namespace rim::train
