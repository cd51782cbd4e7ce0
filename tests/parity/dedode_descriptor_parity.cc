// Parity of DeDoDe descriptors B and G (component dedode_descriptor): dense map and
// describe_keypoints; G's frozen DINOv2 is built from config.frozen_dinov2 and loaded from its
// own file (c.extra["dinov2_weights"]).
#include <torch/torch.h>

#include "data/core/check.h"
#include "infer/nets/dedode.h"
#include "infer/nets/dinov2.h"
#include "tests/parity/dedode_parity_util.h"
#include "tests/parity/parity.h"

namespace rim::parity {
namespace {

weights::TensorMap DescriptorParity(const Case& c) {
  torch::NoGradGuard no_grad;
  const auto& cfg = c.config();
  const auto& encoder = cfg.at("encoder");
  nets::DedodeDescriptorOptions o;
  o.vgg_depth = DedodeVggDepth(encoder);
  o.with_dinov2 = encoder.value("class", "") == "DeDoDe.encoder.VGG_DINOv2";
  o.stages = DedodeStages(cfg.at("decoder"));
  o.descriptor_dim = cfg.at("decoder").at("args").value("num_prototypes", 256);
  if (o.with_dinov2) o.dinov2_dim = o.stages.front().refiner.in_dim;
  nets::DedodeDescriptor descriptor(o);
  LoadStrict(*descriptor, c.weights);
  descriptor->eval();

  weights::TensorMap out;
  at::Tensor tokens;
  if (o.with_dinov2) {
    nets::DinoV2Config vit_cfg = nets::DinoV2Config::FromJson(cfg.at("frozen_dinov2").at("args"));
    nets::DinoVisionTransformer vit(vit_cfg);
    RIM_CHECK(c.extra.count("dinov2_weights")) << "case lacks its DINOv2 weights";
    LoadStrict(*vit, c.extra.at("dinov2_weights"));
    vit->eval();
    nets::AttachDinov2(descriptor, vit);
    tokens = descriptor->PatchTokens(c.Input("image"));
    out.Set("dinov2_features", tokens);
  }
  at::Tensor grid = descriptor->Decode(descriptor->vgg()->forward(c.Input("image")), tokens);
  out.Set("description_grid", grid);
  out.Set("descriptions", nets::SampleDescriptors(grid, c.Input("keypoints")));
  return out;
}

}  // namespace
}  // namespace rim::parity

RIM_REGISTER_PARITY(dedode_descriptor, rim::parity::DescriptorParity);
