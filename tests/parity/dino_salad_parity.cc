// Parity of the whole SALAD VPRModel (component dino_salad): backbone wrapper + aggregator with
// state-dict keys backbone.model.* and aggregator.*. The ViT comes from config.backbone_model
// when the case gives one (a small official ViT), else from the backbone_arch preset name.
// Outputs: descriptor, backbone_features, backbone_token.
#include <torch/torch.h>

#include "data/core/check.h"
#include "infer/nets/vpr_model.h"
#include "infer/weights/state_dict.h"
#include "tests/parity/parity.h"

namespace {

rim::nets::VprModelConfig ConfigFromCase(const nlohmann::json& config) {
  const auto& args = config.at("model").at("args");
  rim::nets::VprModelConfig m;
  if (config.contains("backbone_model")) {
    m.backbone.model = rim::nets::DinoV2Config::FromJson(config.at("backbone_model").at("args"));
  } else {
    m.backbone.model = rim::nets::DinoV2Config::Preset(args.at("backbone_arch").get<std::string>());
  }
  const auto& b = args.value("backbone_config", nlohmann::json::object());
  m.backbone.num_trainable_blocks = b.value("num_trainable_blocks", 2);
  m.backbone.norm_layer = b.value("norm_layer", false);
  const std::string agg = args.value("agg_arch", "SALAD");
  RIM_CHECK(agg == "SALAD" || agg == "salad") << "aggregator " << agg << " is not implemented";
  m.aggregator =
      rim::nets::SaladConfig::FromJson(args.value("agg_config", nlohmann::json::object()));
  return m;
}

rim::weights::TensorMap ComputeDinoSalad(const rim::parity::Case& c) {
  rim::nets::VprModel model(ConfigFromCase(c.config()));
  rim::weights::LoadStateDict(*model, c.weights);
  model->eval();
  rim::nets::VprOutputs r =
      model->ForwardWithDebug(c.Input(c.spec.at("inputs").at(0).get<std::string>()));
  rim::weights::TensorMap out;
  out.Set("descriptor", r.descriptor);
  out.Set("backbone_features", r.backbone.features);
  out.Set("backbone_token", r.backbone.token);
  return out;
}

}  // namespace

RIM_REGISTER_PARITY(dino_salad, ComputeDinoSalad);
