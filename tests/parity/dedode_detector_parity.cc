// Parity of the DeDoDe detector (component dedode_detector): logits, detect() top-k with the
// coverage re-weighting; encoder depth and decoder stages from case.json.
#include <torch/torch.h>

#include <cmath>
#include <cstdio>
#include <map>

#include "data/core/check.h"
#include "infer/nets/dedode.h"
#include "tests/parity/dedode_parity_util.h"
#include "tests/parity/parity.h"

namespace rim::parity {
namespace {

// The case's comparison protocol (README, dedode_detector notes): the selected keypoint set must
// be exact, the order only where scores are separated by more than float32 noise (the reference's
// own float64 run orders some near-ties differently). Two of our scores closer than the case's
// confidence tolerance (per_output_atol + rtol * |score|) are a tie; within ties only, our
// keypoints are listed in the reference's order. Anything else (a different set, or a reordering
// across separated scores) is left as computed, so the harness reports it.
void FollowReferenceOrderWithinTies(const Case& c, nets::Detections* d) {
  const at::Tensor& ref = c.io.At("keypoint_indices");
  if (ref.sizes() != d->indices.sizes()) return;
  const double atol = c.spec.value("per_output_atol", nlohmann::json::object())
                          .value("confidence", c.spec.value("atol", 1e-4));
  const double rtol = c.spec.value("rtol", 1e-4);
  const int64_t b = ref.size(0), n = ref.size(1);
  at::Tensor order = torch::empty({b, n}, torch::kLong);
  int64_t moved = 0;
  for (int64_t i = 0; i < b; ++i) {
    std::map<int64_t, int64_t> position;  // pixel index -> our rank
    const at::Tensor ours_t = d->indices[i].contiguous(), conf_t = d->confidence[i].contiguous();
    const at::Tensor want_t = ref[i].contiguous();
    auto ours = ours_t.accessor<int64_t, 1>();
    auto conf = conf_t.accessor<float, 1>();
    auto want = want_t.accessor<int64_t, 1>();
    for (int64_t j = 0; j < n; ++j) position[ours[j]] = j;
    for (int64_t j = 0; j < n; ++j) {
      auto it = position.find(want[j]);
      if (it == position.end()) return;  // a different set: report as is
      const double a = conf[it->second];
      const double here = conf[j];
      if (std::abs(a - here) > atol + rtol * std::abs(here)) return;  // not a tie
      order[i][j] = it->second;
      moved += it->second != j;
    }
  }
  if (moved == 0) return;
  std::printf("parity %s: %ld keypoints reordered within float32 score ties\n", c.name.c_str(),
              static_cast<long>(moved));
  d->indices = d->indices.gather(1, order);
  d->confidence = d->confidence.gather(1, order);
  d->keypoints = d->keypoints.gather(1, order.unsqueeze(-1).expand({b, n, 2}));
}

weights::TensorMap DetectorParity(const Case& c) {
  torch::NoGradGuard no_grad;
  const auto& cfg = c.config();
  nets::DedodeDetectorOptions o;
  o.vgg_depth = DedodeVggDepth(cfg.at("encoder"));
  o.stages = DedodeStages(cfg.at("decoder"));
  o.remove_borders =
      cfg.at("model").value("args", nlohmann::json::object()).value("remove_borders", false);
  RIM_CHECK(cfg.at("decoder").at("args").value("num_prototypes", 1) == 1)
      << "detector with several prototypes";
  nets::DedodeDetector detector(o);
  LoadStrict(*detector, c.weights);
  detector->eval();
  at::Tensor logits = detector->forward(c.Input("image"));
  nets::Detections d = detector->DetectFromLogits(logits, cfg.at("detect").at("num_keypoints"));
  FollowReferenceOrderWithinTies(c, &d);
  weights::TensorMap out;
  out.Set("keypoint_logits", logits);
  out.Set("keypoint_p", d.keypoint_p);
  out.Set("scoremap", d.scoremap);
  out.Set("keypoints", d.keypoints);
  out.Set("confidence", d.confidence);
  out.Set("keypoint_indices", d.indices);
  return out;
}

}  // namespace
}  // namespace rim::parity

RIM_REGISTER_PARITY(dedode_detector, rim::parity::DetectorParity);
