// `rim export --format onnx`: the RIM inference graph (the same one as the frozen TorchScript
// archive, exported_rim.h) written as an ONNX model at opset 17, the level TensorRT 8.6+ reads.
//
// Each of our modules has an emitter that maps its forward onto ONNX operators, reading the
// module's parameters by their (official) names:
//   DINOv2 ViT        Conv patch embedding, the positional embedding interpolated to the export
//                     size at export time (a constant), LayerNormalization, MatMul attention with
//                     Softmax, GELU in its exact Erf form (opset 17 has no Gelu), LayerScale.
//   SALAD             token-wise MatMuls, the Sinkhorn iterations unrolled with ReduceLogSumExp,
//                     the aggregation as one batched MatMul, L2 normalisations (ReduceL2 + Max).
//   VGG streams       Conv with every BatchNorm folded in, Relu, MaxPool.
//   DeDoDe decoders   ConvRefiners (BatchNorms folded), Resize (bilinear; bicubic A = -0.75 for the
//                     detector's logits), Concat/Slice for the context channels.
//   detector top-k    Softmax over all pixels, the 51-tap coverage Gaussian as two Convs, Pow,
//                     TopK, Gather of the keypoint grid.
//   sampling          GridSample (bilinear, zero padding, align_corners 0).
// Shapes (batch, height, width, keypoints) are fixed. The outputs are named as the archive's
// (`global`, `dense`, `keypoints`, `scores`, `descriptors`), and the archive's rim.json (plus
// "graph": "onnx", "opset" and "precision") is the model's metadata_props entry "rim.json".
//
// --half (OnnxExportOptions::half) stores the weights in float16 and runs the ViT, the SALAD
// MLPs, the VGG streams and the decoders in float16; the input and every output stay float32,
// and the numerically delicate parts (Sinkhorn, the aggregation and normalisations, the detector
// logits and its image-wide softmax, top-k, the dense map's accumulation) run in float32.
#pragma once

#include <string>

#include "infer/export/exported_rim.h"
#include "infer/export/onnx_graph.h"
#include "infer/nets/dedode.h"
#include "infer/nets/rim_model.h"
#include "infer/nets/vpr_model.h"

namespace rim::deploy {

struct OnnxExportOptions {
  bool half = false;  // float16 weights and activations (input and outputs float32)
};

// Writes `model` (eval mode, left unchanged) as an ONNX file at the options' fixed size; the
// graph passes onnx::checker and strict shape inference before it is written (atomically).
// Returns the metadata (ExportInfo) written as metadata_props["rim.json"].
ExportInfo ExportRimModelOnnx(nets::RimModel& model, const ExportOptions& options,
                              const OnnxExportOptions& onnx_options, const std::string& path);

// The metadata JSON of an ONNX export: the archive's rim.json plus graph/opset/precision.
nlohmann::json OnnxMetadata(const ExportInfo& info, const OnnxExportOptions& onnx_options);

// ---------------------------------------------------------------------------------------------
// The emitters, also used to export single components (the parity cases' graphs). `x` names a
// value of the graph's current float type unless stated otherwise.

struct OnnxBackboneValues {
  std::string tokens;    // (B, 1 + R + N, D) after the final norm (if any)
  std::string token;     // (B, D) cls token
  std::string patches;   // (B, N, D) patch tokens, row-major (h, w)
  std::string features;  // (B, D, H/14, W/14)
};

// DINOv2's prepare_tokens + blocks [+ norm] on an image (B, 3, H, W).
std::string EmitDinoV2(OnnxGraph& g, nets::DinoVisionTransformer& vit, const std::string& image,
                       int64_t batch, int64_t height, int64_t width, bool final_norm);
// SALAD's backbone wrapper (DinoV2Backbone::forward).
OnnxBackboneValues EmitBackbone(OnnxGraph& g, nets::DinoV2Backbone& backbone,
                                const std::string& image, int64_t batch, int64_t height,
                                int64_t width);
// SALAD on patch tokens (B, N, C) and the cls token (B, C): the float32 global descriptor.
std::string EmitSalad(OnnxGraph& g, nets::Salad& salad, const std::string& patches,
                      const std::string& token, int64_t batch, int64_t num_patches);
// The VGG stream's maps (strides 1, 2, 4, 8), finest first, with their (channels, h, w).
struct OnnxMap {
  std::string value;
  int64_t channels = 0, height = 0, width = 0;
};
std::vector<OnnxMap> EmitVgg(OnnxGraph& g, nets::VggFeatures& vgg, const std::string& image,
                             int64_t height, int64_t width);
// The RIM student's dense map (B, descriptor_dim, H, W), float32, from the image and the token
// map (B, D, H/14, W/14).
std::string EmitStudent(OnnxGraph& g, nets::RimStudent& student, const std::string& image,
                        const std::string& token_map, int64_t batch, int64_t height, int64_t width);
// The detector's keypoint logits (B, 1, H, W), float32.
std::string EmitDetectorLogits(OnnxGraph& g, nets::DedodeDetector& detector,
                               const std::string& image, int64_t batch, int64_t height,
                               int64_t width);
// A DeDoDe descriptor's dense map (B, descriptor_dim, H, W), float32 (DedodeDescriptor::Decode on
// its VGG stream). B takes no token map; G decodes the token map (B, C, H/14, W/14) of its
// attached DINOv2, which the caller emits (EmitDinoV2): the ViT is attached, not owned.
std::string EmitDedodeDescriptor(OnnxGraph& g, nets::DedodeDescriptor& descriptor,
                                 const std::string& image, const std::string& token_map,
                                 int64_t batch, int64_t height, int64_t width);
// DetectFromLogits: float32 keypoints (B, N, 2) and scores (B, N) from float32 logits.
struct OnnxDetections {
  std::string keypoints, scores;
};
OnnxDetections EmitTopK(OnnxGraph& g, const std::string& logits, int64_t batch, int64_t height,
                        int64_t width, int64_t num_keypoints, bool remove_borders);
// SampleDescriptors: float32 dense (B, C, H, W) at float32 keypoints (B, N, 2) -> (B, N, C).
std::string EmitSampleDescriptors(OnnxGraph& g, const std::string& dense,
                                  const std::string& keypoints);

}  // namespace rim::deploy
