// Configurations of the DeDoDe descriptor (the distillation teacher) and of the RIM student as
// JSON, for the metadata of our safetensors checkpoints ("config"), and read from the shapes of an
// official state dict (dedode_descriptor_G.pth carries no config). Also the tiny presets (same
// code, small widths) used by tests, smoke runs and the synthetic-world demo.
//
// JSON layout (keys = the option field names):
//   stage:   {"scale": "14", "in_dim", "hidden_dim", "out_dim", "dw", "kernel_size",
//             "hidden_blocks", "residual"}
//   teacher: {"vgg_depth", "descriptor_dim", "with_dinov2", "dinov2_dim", "stages": [stage...]}
//   student: {"token_dim", "bridge": "native768|mlp|conv", "adapter_dim", "adapter_hidden",
//             "vgg_depth", "descriptor_dim", "stages": [stage...]}
// Unknown keys are an error; missing keys keep the defaults.
#pragma once

#include <map>
#include <nlohmann/json_fwd.hpp>
#include <string>
#include <vector>

#include "infer/nets/dedode.h"
#include "infer/nets/rim_student.h"
#include "infer/weights/tensor_map.h"

namespace rim::nets {

nlohmann::json DecoderStagesToJson(const std::vector<DecoderStage>& stages);
std::vector<DecoderStage> DecoderStagesFromJson(const nlohmann::json& j);

nlohmann::json DedodeDescriptorOptionsToJson(const DedodeDescriptorOptions& o);
DedodeDescriptorOptions DedodeDescriptorOptionsFromJson(const nlohmann::json& j);

nlohmann::json RimStudentOptionsToJson(const RimStudentOptions& o);
RimStudentOptions RimStudentOptionsFromJson(const nlohmann::json& j);

// The decoder stages of a state dict (keys decoder.layers.<scale>.*), coarse to fine: widths from
// block1 and out_conv, the hidden-block count, kernel and depthwise flag from the hidden blocks
// (residual, as the model zoo builds them). `what` names the source in errors.
std::vector<DecoderStage> DecoderStagesFromStateDict(const weights::TensorMap& state,
                                                     const std::string& what);

// Options of a DeDoDe descriptor state dict (official key names): G when encoder.vgg.* is there,
// the VGG depth from the number of encoder convs (6/8/12 -> 11/13/19), every decoder stage's
// widths, kernel and hidden-block count from its tensors (residual as the model zoo builds them).
DedodeDescriptorOptions DedodeDescriptorOptionsFromStateDict(const weights::TensorMap& state);

// Tiny DeDoDe-G: VGG11-BN stream, decoder widths 64/64/32/16/16 with 2 hidden blocks, on a ViT of
// width `dinov2_dim` (DinoV2Config::Tiny: 64); descriptor_dim channels.
DedodeDescriptorOptions TinyDedodeDescriptorGOptions(int64_t dinov2_dim = 64,
                                                     int64_t descriptor_dim = 256);
// The tiny decoder stages (coarse to fine, "14" first) for a top input of `top_in` channels.
std::vector<DecoderStage> TinyDescriptorGStages(int64_t top_in, int64_t descriptor_dim = 256);
// Tiny native student on `token_dim` tokens (VprModelConfig::Tiny: 64), VGG11-BN stream.
RimStudentOptions TinyRimStudentOptions(int64_t token_dim = 64, int64_t descriptor_dim = 256);

// RIM student checkpoints: safetensors of the RimStudent state dict (its own key names:
// encoder.vgg.layers.N.*, decoder.layers.<scale>.*, adapter.*) with metadata "model" =
// "rim.student" and "config" = RimStudentOptionsToJson (plus `extra_metadata`).
void SaveRimStudent(const std::string& path, RimStudent& student,
                    const std::map<std::string, std::string>& extra_metadata = {});
// Strict by-name load; the options come from metadata "config". Eval mode.
RimStudent LoadRimStudent(const std::string& path);

}  // namespace rim::nets
