// Parity of the DINOv2 ViT (component dinov2_vit) with the official DinoVisionTransformer.
// The module is built from case.json config.model.args; for every input X listed in the case the
// outputs X.x_norm_clstoken, X.x_norm_patchtokens (forward_features), X.block0_out (raw output
// of blocks[0]) and X.tokens_with_pos (prepare_tokens_with_masks) are computed.
#include <torch/torch.h>

#include "infer/nets/dinov2.h"
#include "infer/weights/state_dict.h"
#include "tests/parity/parity.h"

namespace {

rim::weights::TensorMap ComputeDinoV2(const rim::parity::Case& c) {
  using rim::nets::DinoV2Config;
  rim::nets::DinoVisionTransformer vit(DinoV2Config::FromJson(c.config().at("model").at("args")));
  rim::weights::LoadStateDict(*vit, c.weights);
  vit->eval();
  rim::weights::TensorMap out;
  for (const auto& input_name : c.spec.at("inputs")) {
    const std::string x_name = input_name.get<std::string>();
    const at::Tensor& x = c.Input(x_name);
    at::Tensor tokens = vit->PrepareTokens(x);
    out.Set(x_name + ".tokens_with_pos", tokens);
    out.Set(x_name + ".block0_out", vit->RunBlocks(tokens, 0, 1));
    rim::nets::DinoV2Features f = vit->ForwardFeatures(x);
    out.Set(x_name + ".x_norm_clstoken", f.x_norm_clstoken);
    out.Set(x_name + ".x_norm_patchtokens", f.x_norm_patchtokens);
  }
  return out;
}

}  // namespace

RIM_REGISTER_PARITY(dinov2_vit, ComputeDinoV2);
