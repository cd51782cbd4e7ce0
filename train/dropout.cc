#include "train/dropout.h"

#include "data/core/check.h"
#include "infer/weights/state_dict.h"

namespace rim::train {

void CheckAggregatorDropout(double p) {
  RIM_CHECK(p >= 0 && p < 1) << "--dropout (the aggregator dropout) must be in [0, 1), got " << p;
}

nets::VprModel WithAggregatorDropout(const nets::VprModel& model, double p) {
  CheckAggregatorDropout(p);
  nets::VprModelConfig config = model->config();
  if (config.aggregator.dropout == p) return model;
  config.aggregator.dropout = p;
  nets::VprModel with(config);
  weights::LoadStateDict(*with, weights::StateDict(*model));
  if (!model->is_training()) with->eval();
  return with;
}

}  // namespace rim::train
