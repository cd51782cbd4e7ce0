// The "rim" backend: one shared forward of nets::RimModel (infer/nets/rim_model.h).
#include "data/core/check.h"
#include "infer/localize/features.h"

namespace rim::localize {

std::unique_ptr<FeatureBackend> MakeRimBackend(const BackendOptions& options) {
  RIM_FAIL() << "backend 'rim' needs nets::RimModel (infer/nets/rim_model.h), which is not in this build yet";
}

}  // namespace rim::localize
