// Fine-tuning with another aggregator dropout than the start model was trained with (`--dropout`
// of `rim train stage1` / `pretrain`).
#pragma once

#include "infer/nets/vpr_model.h"

namespace rim::train {

// The same weights in a model whose SALAD aggregator drops out with probability `p` in training
// (the config records it; evaluation is unchanged, dropout being training-only). `model` itself is
// left as it was (and returned as it is when it already drops out with `p`).
nets::VprModel WithAggregatorDropout(const nets::VprModel& model, double p);

// Refuses a dropout outside [0, 1) (NaN included), naming the flag.
void CheckAggregatorDropout(double p);

}  // namespace rim::train
