// Parity of DeDoDe's VGG encoders (component dedode_vgg_encoder): the inputs of every
// MaxPool2d of vgg{11,13,19}_bn().features, depth from case.json.
#include <torch/torch.h>

#include "data/core/check.h"
#include "infer/nets/dedode.h"
#include "tests/parity/dedode_parity_util.h"
#include "tests/parity/parity.h"

namespace rim::parity {
namespace {

weights::TensorMap VggEncoderParity(const Case& c) {
  torch::NoGradGuard no_grad;
  nets::VggOptions o;
  o.depth = DedodeVggDepth(c.config().at("model"));
  o.container = "layers";
  nets::VggFeatures vgg(o);
  LoadStrict(*vgg, c.weights);
  vgg->eval();
  std::vector<at::Tensor> feats = vgg->forward(c.Input("image"));
  weights::TensorMap out;
  const char* names[] = {"feat_stride1", "feat_stride2", "feat_stride4", "feat_stride8"};
  for (size_t i = 0; i < feats.size() && i < 4; ++i) out.Set(names[i], feats[i]);
  return out;
}

}  // namespace
}  // namespace rim::parity

RIM_REGISTER_PARITY(dedode_vgg_encoder, rim::parity::VggEncoderParity);
