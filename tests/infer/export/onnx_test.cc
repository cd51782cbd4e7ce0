// `rim export --format onnx`: the graph writer (checker, shape inference, metadata) and every
// emitter run in a real runtime — ONNX Runtime's CPU provider through npm's onnxruntime-node
// (scripts/onnx_run.js) — and compared with the C++ modules on fixed images. The runtime tests
// skip with a message when node or the package is missing (scripts/setup installs both).
#include "infer/export/onnx_rim.h"

#include <gtest/gtest.h>
#include <torch/torch.h>

#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <set>
#include <sstream>

#include "data/core/check.h"
#include "data/core/fs.h"
#include "infer/nets/dedode.h"
#include "tests/infer/export/ort_util.h"
#include "tests/test_util.h"

namespace rim::deploy {
namespace {

namespace fs = std::filesystem;
using test::FixedImages;
using test::MaxAbs;
using test::MinCosine;
using test::OrtUnavailable;
using test::RunOrt;

// Keypoints (B, N, 2) -> pixel indices row * W + col.
at::Tensor PixelIndex(const at::Tensor& kps, int64_t h, int64_t w) {
  at::Tensor col = ((kps.select(-1, 0) + 1) * w / 2 - 0.5).round().to(torch::kLong);
  at::Tensor row = ((kps.select(-1, 1) + 1) * h / 2 - 0.5).round().to(torch::kLong);
  return row * w + col;
}

// The same keypoints as the reference, allowing float32 score ties: a pixel selected by only one
// side must score (in the reference scoremap) within `tie` of the reference's N-th score.
// Returns the number of such tie swaps.
int ExpectSameKeypoints(const at::Tensor& ours, const at::Tensor& ref,
                        const at::Tensor& ref_scoremap, int64_t h, int64_t w, double tie) {
  int swaps = 0;
  const at::Tensor a = PixelIndex(ours, h, w), r = PixelIndex(ref, h, w);
  for (int64_t b = 0; b < ours.size(0); ++b) {
    const at::Tensor flat = ref_scoremap[b].reshape({-1});
    const double kth = std::get<0>(torch::topk(flat, ref.size(1))).min().item<double>();
    auto va = a[b].contiguous(), vr = r[b].contiguous();
    std::set<int64_t> sa(va.data_ptr<int64_t>(), va.data_ptr<int64_t>() + va.numel());
    std::set<int64_t> sr(vr.data_ptr<int64_t>(), vr.data_ptr<int64_t>() + vr.numel());
    EXPECT_EQ(sa.size(), static_cast<size_t>(ours.size(1))) << "duplicate keypoints";
    for (const std::set<int64_t>* s : {&sa, &sr}) {
      const std::set<int64_t>& other = s == &sa ? sr : sa;
      for (int64_t i : *s) {
        if (other.count(i)) continue;
        ++swaps;
        const double score = flat[i].item<double>();
        EXPECT_NEAR(score, kth, tie) << "image " << b << ": pixel " << i
                                     << " is selected by one side only and is no score tie";
      }
    }
  }
  return swaps / 2;
}

class OnnxExportTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = test::MakeTempDir("rim_onnx");
    nets::RimModelSources sources;
    sources.preset = "tiny";
    sources.seed = 21;
    model_ = nets::BuildRimModel(sources);
  }
  void TearDown() override { fs::remove_all(dir_); }

  std::string dir_;
  nets::RimModel model_{nullptr};
};

// ---------------------------------------------------------------------------------------------
// The writer core

TEST(OnnxGraph, CheckerShapeInferenceAndMetadata) {
  const std::string dir = test::MakeTempDir("rim_onnx_graph");
  {
    OnnxGraph g("t");
    const std::string x = g.Input("x", {2, 3}, OnnxType::kFloat);
    const std::string y = g.Op("Add", {g.Op("Relu", {x}), g.Weight(torch::ones({3}), "b")});
    g.Output(y, "y", {2, 3}, OnnxType::kFloat);
    g.Save(dir + "/t.onnx", {{"rim.json", "{}"}}, "0", "doc");
    const OnnxFileInfo info = ReadOnnxFile(dir + "/t.onnx");
    EXPECT_EQ(info.opset, 17);
    EXPECT_EQ(info.ir_version, OnnxGraph::kIrVersion);
    EXPECT_EQ(info.producer, "rim");
    EXPECT_EQ(info.inputs, std::vector<std::string>{"x"});
    EXPECT_EQ(info.outputs, std::vector<std::string>{"y"});
    EXPECT_EQ(info.metadata.at("rim.json"), "{}");
    EXPECT_EQ(info.op_counts.at("Relu"), 1);
    EXPECT_EQ(info.initializer_elements.at("FLOAT"), 3);
  }
  {
    // A declared output shape that the graph does not produce: strict shape inference refuses.
    OnnxGraph g("t");
    g.Output(g.Op("Relu", {g.Input("x", {2, 3}, OnnxType::kFloat)}), "y", {2, 4}, OnnxType::kFloat);
    try {
      g.Serialize({}, "0", "");
      ADD_FAILURE() << "expected rim::Error";
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find("shape inference"), std::string::npos) << e.what();
    }
  }
  {
    // A node reading a value nobody defines: the checker refuses.
    OnnxGraph g("t");
    g.Input("x", {2, 3}, OnnxType::kFloat);
    g.Output(g.Op("Relu", {"nope"}), "y", {2, 3}, OnnxType::kFloat);
    try {
      g.Serialize({}, "0", "");
      ADD_FAILURE() << "expected rim::Error";
    } catch (const Error& e) {
      EXPECT_NE(std::string(e.what()).find("checker"), std::string::npos) << e.what();
    }
  }
  // Half weights are stored as float16.
  {
    OnnxGraph g("t");
    g.set_float_type(OnnxType::kHalf);
    const std::string x =
        g.Cast(g.Input("x", {4}, OnnxType::kFloat), OnnxType::kFloat, OnnxType::kHalf);
    const std::string y = g.Op("Mul", {x, g.Weight(torch::full({4}, 2.0), "w")});
    g.Output(g.Cast(y, OnnxType::kHalf, OnnxType::kFloat), "y", {4}, OnnxType::kFloat);
    g.Save(dir + "/h.onnx", {}, "0", "");
    EXPECT_EQ(ReadOnnxFile(dir + "/h.onnx").initializer_elements.at("FLOAT16"), 4);
  }
  try {
    ReadOnnxFile(dir + "/missing.onnx");
    ADD_FAILURE() << "expected rim::Error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("missing.onnx"), std::string::npos) << e.what();
  }
  fs::remove_all(dir);
}

// ---------------------------------------------------------------------------------------------
// Components, each its own graph, in ONNX Runtime

// DINOv2 as SALAD wraps it: tokens through the blocks and the final norm, the cls token and the
// (B, D, h, w) feature map, at a non-square size (the interpolated positional embedding).
TEST_F(OnnxExportTest, DinoV2BackboneInOnnxRuntime) {
  SKIP_WITHOUT_ORT();
  nets::DinoV2Backbone backbone = model_->retriever()->backbone();
  const int64_t b = 2, h = 56, w = 70;
  OnnxGraph g("backbone");
  const OnnxBackboneValues v =
      EmitBackbone(g, backbone, g.Input("images", {b, 3, h, w}, OnnxType::kFloat), b, h, w);
  const int64_t d = backbone->config().model.embed_dim;
  g.Output(v.token, "token", {b, d}, OnnxType::kFloat);
  g.Output(v.features, "features", {b, d, h / 14, w / 14}, OnnxType::kFloat);
  g.Save(dir_ + "/backbone.onnx", {}, "test", "");
  const at::Tensor x = FixedImages(b, h, w);
  auto ort = RunOrt(dir_ + "/backbone.onnx", {{"images", x}}, dir_);
  torch::NoGradGuard no_grad;
  const nets::BackboneOutput ref = backbone->forward(x);
  const double dt = MaxAbs(ort.at("token"), ref.token),
               df = MaxAbs(ort.at("features"), ref.features);
  std::printf("[onnx] DINOv2 backbone: max |ORT - C++| token %.3g, features %.3g\n", dt, df);
  EXPECT_LT(dt, 1e-4);
  EXPECT_LT(df, 1e-4);
}

// The other DINOv2 variants the emitter maps: register tokens, SwiGLU FFN, no LayerScale.
TEST_F(OnnxExportTest, DinoV2RegistersSwiGluInOnnxRuntime) {
  SKIP_WITHOUT_ORT();
  nets::DinoV2Config c = nets::DinoV2Config::Tiny();
  c.num_register_tokens = 4;
  c.ffn_layer = "swiglufused";
  c.init_values = 0;
  torch::manual_seed(3);
  nets::DinoVisionTransformer vit(c);
  nets::InitDinoV2Weights(vit);
  vit->eval();
  const int64_t b = 1, h = 42, w = 56;
  OnnxGraph g("vit");
  const std::string t =
      EmitDinoV2(g, vit, g.Input("images", {b, 3, h, w}, OnnxType::kFloat), b, h, w, true);
  g.Output(t, "tokens", {b, 1 + 4 + 12, c.embed_dim}, OnnxType::kFloat);
  g.Save(dir_ + "/vit.onnx", {}, "test", "");
  const at::Tensor x = FixedImages(b, h, w);
  auto ort = RunOrt(dir_ + "/vit.onnx", {{"images", x}}, dir_);
  torch::NoGradGuard no_grad;
  const nets::DinoV2Features f = vit->ForwardFeatures(x);
  const at::Tensor ref = vit->Norm(f.x_prenorm);
  const double diff = MaxAbs(ort.at("tokens"), ref);
  std::printf("[onnx] DINOv2 (registers, SwiGLU): max |ORT - C++| %.3g\n", diff);
  EXPECT_LT(diff, 1e-4);
}

// SALAD on the backbone: the global descriptor (Sinkhorn unrolled).
TEST_F(OnnxExportTest, SaladGlobalInOnnxRuntime) {
  SKIP_WITHOUT_ORT();
  nets::VprModel retriever = model_->retriever();
  nets::DinoV2Backbone backbone = retriever->backbone();
  nets::Salad salad = retriever->aggregator();
  const int64_t b = 2, h = 56, w = 70;
  OnnxGraph g("salad");
  const OnnxBackboneValues v =
      EmitBackbone(g, backbone, g.Input("images", {b, 3, h, w}, OnnxType::kFloat), b, h, w);
  g.Output(EmitSalad(g, salad, v.patches, v.token, b, (h / 14) * (w / 14)), "global",
           {b, salad->config().DescriptorDim()}, OnnxType::kFloat);
  g.Save(dir_ + "/salad.onnx", {}, "test", "");
  EXPECT_EQ(ReadOnnxFile(dir_ + "/salad.onnx").op_counts.at("ReduceLogSumExp"),
            2 * salad->config().sinkhorn_iters);
  const at::Tensor x = FixedImages(b, h, w);
  auto ort = RunOrt(dir_ + "/salad.onnx", {{"images", x}}, dir_);
  torch::NoGradGuard no_grad;
  const at::Tensor ref = retriever->forward(x);
  const double cos = MinCosine(ort.at("global"), ref), diff = MaxAbs(ort.at("global"), ref);
  std::printf("[onnx] SALAD global: min cosine %.9f, max |ORT - C++| %.3g\n", cos, diff);
  EXPECT_GT(cos, 0.9999);
  EXPECT_LT(diff, 1e-5);
}

// The student: VGG stream (BatchNorms folded) + decoder on a given token map.
TEST_F(OnnxExportTest, StudentVggDecoderInOnnxRuntime) {
  SKIP_WITHOUT_ORT();
  nets::RimStudent student = model_->student();
  const int64_t b = 1, h = 56, w = 70, d = student->options().token_dim;
  OnnxGraph g("student");
  const std::string images = g.Input("images", {b, 3, h, w}, OnnxType::kFloat);
  const std::string tokens = g.Input("tokens", {b, d, h / 14, w / 14}, OnnxType::kFloat);
  const int64_t c = student->options().descriptor_dim;
  g.Output(EmitStudent(g, student, images, tokens, b, h, w), "dense", {b, c, h, w},
           OnnxType::kFloat);
  g.Save(dir_ + "/student.onnx", {}, "test", "");
  const OnnxFileInfo info = ReadOnnxFile(dir_ + "/student.onnx");
  EXPECT_EQ(info.op_counts.count("BatchNormalization"), 0u) << "BatchNorms must be folded";
  const at::Tensor x = FixedImages(b, h, w);
  torch::manual_seed(4);
  const at::Tensor t = torch::randn({b, d, h / 14, w / 14});
  auto ort = RunOrt(dir_ + "/student.onnx", {{"images", x}, {"tokens", t}}, dir_);
  torch::NoGradGuard no_grad;
  const at::Tensor ref = student->forward(x, t);
  const double diff = MaxAbs(ort.at("dense"), ref);
  std::printf("[onnx] student (VGG + decoder): max |ORT - C++| %.3g (max |dense| %.3g)\n", diff,
              ref.abs().max().item<double>());
  EXPECT_LT(diff, 1e-4);
}

// The detector: logits, then top-k keypoints and their scores.
TEST_F(OnnxExportTest, DetectorTopKInOnnxRuntime) {
  SKIP_WITHOUT_ORT();
  nets::DedodeDetector detector = model_->detector();
  const int64_t b = 2, h = 56, w = 70, n = 60;
  OnnxGraph g("detector");
  const std::string logits =
      EmitDetectorLogits(g, detector, g.Input("images", {b, 3, h, w}, OnnxType::kFloat), b, h, w);
  g.Output(logits, "logits", {b, 1, h, w}, OnnxType::kFloat);
  const OnnxDetections d = EmitTopK(g, logits, b, h, w, n, false);
  g.Output(d.keypoints, "keypoints", {b, n, 2}, OnnxType::kFloat);
  g.Output(d.scores, "scores", {b, n}, OnnxType::kFloat);
  g.Save(dir_ + "/detector.onnx", {}, "test", "");
  const at::Tensor x = FixedImages(b, h, w);
  auto ort = RunOrt(dir_ + "/detector.onnx", {{"images", x}}, dir_);
  torch::NoGradGuard no_grad;
  const at::Tensor ref_logits = detector->forward(x);
  const nets::Detections ref = detector->DetectFromLogits(ref_logits, n);
  const double dl = MaxAbs(ort.at("logits"), ref_logits);
  const double max_score = ref.confidence.max().item<double>();
  const int swaps =
      ExpectSameKeypoints(ort.at("keypoints"), ref.keypoints, ref.scoremap, h, w, 1e-5 * max_score);
  const double ds = MaxAbs(std::get<0>(ort.at("scores").sort(-1, true)),
                           std::get<0>(ref.confidence.sort(-1, true)));
  std::printf(
      "[onnx] detector: max |ORT - C++| logits %.3g, scores %.3g (max %.3g), %d tie swaps\n", dl,
      ds, max_score, swaps);
  EXPECT_LT(dl, 1e-4);
  EXPECT_LT(ds, 1e-5 * max_score);
}

// ---------------------------------------------------------------------------------------------
// The whole model

struct FullComparison {
  double global_cos = 0, global_diff = 0, dense_diff = 0, score_diff = 0, desc_diff = 0,
         desc_at_ort_diff = 0;
  int swaps = 0, reordered = 0;
};

FullComparison CompareFull(nets::RimModel& model, const std::map<std::string, at::Tensor>& ort,
                           const at::Tensor& x, int64_t n, double tie) {
  torch::NoGradGuard no_grad;
  const int64_t h = x.size(2), w = x.size(3);
  const nets::RimOutput ref = model->forward(x, n);
  const nets::Detections det =
      model->detector()->DetectFromLogits(model->detector()->forward(x), n);
  FullComparison c;
  c.global_cos = MinCosine(ort.at("global"), ref.global);
  c.global_diff = MaxAbs(ort.at("global"), ref.global);
  c.dense_diff = MaxAbs(ort.at("dense"), ref.dense);
  c.swaps = ExpectSameKeypoints(ort.at("keypoints"), ref.keypoints, det.scoremap, h, w, tie);
  c.score_diff =
      MaxAbs(std::get<0>(ort.at("scores").sort(-1, true)), std::get<0>(ref.scores.sort(-1, true)));
  // The descriptors at the runtime's own keypoints, sampled from the C++ dense map.
  c.desc_at_ort_diff =
      MaxAbs(ort.at("descriptors"), nets::SampleDescriptors(ref.dense, ort.at("keypoints")));
  // Row by row where both list the same keypoint at the same rank (near-ties may reorder).
  const at::Tensor same = (ort.at("keypoints") == ref.keypoints).all(-1);  // (B, N)
  c.reordered = static_cast<int>(same.numel() - same.sum().item<int64_t>());
  const at::Tensor rows =
      (ort.at("descriptors") - ref.descriptors).abs().amax(-1).masked_select(same);
  c.desc_diff = rows.numel() > 0 ? rows.max().item<double>() : 0.0;
  return c;
}

TEST_F(OnnxExportTest, FullModelMatchesRimModelInOnnxRuntime) {
  ExportOptions o;
  o.height = 70;
  o.width = 84;
  o.batch = 2;
  o.num_keypoints = 50;
  const std::string path = dir_ + "/rim.onnx";
  const ExportInfo info = ExportRimModelOnnx(model_, o, {}, path);
  EXPECT_EQ(info.outputs,
            (std::vector<std::string>{"global", "dense", "keypoints", "scores", "descriptors"}));
  const OnnxFileInfo file = ReadOnnxFile(path);
  EXPECT_EQ(file.opset, 17);
  EXPECT_EQ(file.inputs, std::vector<std::string>{"images"});
  EXPECT_EQ(file.outputs, info.outputs);
  for (const char* op : {"BatchNormalization", "Gelu", "Loop", "If"}) {
    EXPECT_EQ(file.op_counts.count(op), 0u) << op;
  }
  const nets::RimModelConfig& cfg = model_->config();
  EXPECT_EQ(file.op_counts.at("Erf"), cfg.retriever.backbone.model.depth);
  EXPECT_EQ(file.op_counts.at("LayerNormalization"), 2 * cfg.retriever.backbone.model.depth + 1);
  EXPECT_EQ(file.op_counts.at("ReduceLogSumExp"), 2 * cfg.retriever.aggregator.sinkhorn_iters);
  EXPECT_EQ(file.op_counts.at("TopK"), 1);
  EXPECT_EQ(file.op_counts.at("GridSample"), 1);
  // rim.json: the archive's metadata plus graph, opset and precision.
  const nlohmann::json meta = nlohmann::json::parse(file.metadata.at("rim.json"));
  EXPECT_EQ(ExportInfo::FromJson(meta).ToJson(), info.ToJson());
  EXPECT_EQ(meta.at("graph"), "onnx");
  EXPECT_EQ(meta.at("opset"), 17);
  EXPECT_EQ(meta.at("precision"), "float32");

  SKIP_WITHOUT_ORT();
  const at::Tensor x = FixedImages(o.batch, o.height, o.width);
  auto ort = RunOrt(path, {{"images", x}}, dir_);
  torch::NoGradGuard no_grad;
  const double max_score = model_->forward(x, o.num_keypoints).scores.max().item<double>();
  const FullComparison c = CompareFull(model_, ort, x, o.num_keypoints, 1e-5 * max_score);
  std::printf(
      "[onnx] full model float32: global min cosine %.9f (max diff %.3g), dense %.3g, scores %.3g, "
      "descriptors %.3g (at ORT keypoints %.3g), %d tie swaps, %d reordered\n",
      c.global_cos, c.global_diff, c.dense_diff, c.score_diff, c.desc_diff, c.desc_at_ort_diff,
      c.swaps, c.reordered);
  EXPECT_GT(c.global_cos, 0.9999);
  EXPECT_LT(c.dense_diff, 1e-4);
  EXPECT_LT(c.desc_diff, 1e-4);
  EXPECT_LT(c.desc_at_ort_diff, 1e-4);
  EXPECT_LT(c.score_diff, 1e-5 * max_score);
}

// --half: float16 weights and activations (input and outputs float32), the delicate parts in
// float32; compared with the float32 C++ model at looser, measured bounds.
TEST_F(OnnxExportTest, HalfModelInOnnxRuntime) {
  ExportOptions o;
  o.height = 70;
  o.width = 84;
  o.batch = 2;
  o.num_keypoints = 50;
  OnnxExportOptions half;
  half.half = true;
  const std::string path = dir_ + "/rim_half.onnx";
  ExportRimModelOnnx(model_, o, half, path);
  const OnnxFileInfo file = ReadOnnxFile(path);
  EXPECT_EQ(nlohmann::json::parse(file.metadata.at("rim.json")).at("precision"), "float16");
  // Nearly all weights are float16 (float32: Sinkhorn marginals, coverage taps, keypoint grid).
  EXPECT_GT(file.initializer_elements.at("FLOAT16"), 20 * file.initializer_elements.at("FLOAT"));
  SKIP_WITHOUT_ORT();
  const at::Tensor x = FixedImages(o.batch, o.height, o.width);
  auto ort = RunOrt(path, {{"images", x}}, dir_);
  for (const auto& [name, t] : ort) EXPECT_EQ(t.scalar_type(), torch::kFloat) << name;
  torch::NoGradGuard no_grad;
  const nets::RimOutput ref = model_->forward(x, o.num_keypoints);
  const double cos = MinCosine(ort.at("global"), ref.global);
  const double dense = MaxAbs(ort.at("dense"), ref.dense) / ref.dense.abs().max().item<double>();
  const double dense_cos = MinCosine(ort.at("dense").flatten(1), ref.dense.flatten(1));
  // Keypoints: the share of the float32 set that float16 finds too.
  const at::Tensor a = PixelIndex(ort.at("keypoints"), o.height, o.width);
  const at::Tensor r = PixelIndex(ref.keypoints, o.height, o.width);
  const double shared =
      (a.unsqueeze(2) == r.unsqueeze(1)).any(2).to(torch::kFloat).mean().item<double>();
  const double desc =
      MaxAbs(ort.at("descriptors"), nets::SampleDescriptors(ort.at("dense"), ort.at("keypoints")));
  std::printf(
      "[onnx] full model float16: global min cosine %.6f, dense max |diff| / max |dense| %.3g "
      "(cosine "
      "%.6f), keypoints shared with float32 %.1f %%, descriptors vs the graph's own dense %.3g\n",
      cos, dense, dense_cos, 100 * shared, desc);
  EXPECT_GT(cos, 0.999);
  EXPECT_GT(dense_cos, 0.999);
  EXPECT_GT(shared, 0.8);
  EXPECT_LT(desc, 1e-5);
}

// The paper shapes (ViT-B/14 + SALAD 8448, VGG19-BN student, detector L) at 322 x 322 with 2,000
// keypoints, random weights: minutes on a 2-core CPU, so only with RIM_ONNX_PAPER=1.
TEST(OnnxExportPaper, PaperShapesInOnnxRuntime) {
  if (!std::getenv("RIM_ONNX_PAPER"))
    GTEST_SKIP() << "set RIM_ONNX_PAPER=1 to compare the paper shapes (slow)";
  SKIP_WITHOUT_ORT();
  const std::string dir = test::MakeTempDir("rim_onnx_paper");
  nets::RimModelSources sources;
  sources.preset = "paper";
  nets::RimModel model = nets::BuildRimModel(sources);
  ExportOptions o;  // 322 x 322, batch 1, 2,000 keypoints
  ExportRimModelOnnx(model, o, {}, dir + "/rim.onnx");
  const at::Tensor x = FixedImages(o.batch, o.height, o.width);
  auto ort = RunOrt(dir + "/rim.onnx", {{"images", x}}, dir);
  fs::remove_all(dir);
  torch::NoGradGuard no_grad;
  const double max_score = model->forward(x, o.num_keypoints).scores.max().item<double>();
  const FullComparison c = CompareFull(model, ort, x, o.num_keypoints, 1e-5 * max_score);
  std::printf(
      "[onnx] paper shapes float32: global min cosine %.9f (max diff %.3g), dense %.3g, scores "
      "%.3g "
      "(max %.3g), descriptors %.3g (at ORT keypoints %.3g), %d tie swaps, %d of %ld reordered "
      "within "
      "ties\n",
      c.global_cos, c.global_diff, c.dense_diff, c.score_diff, max_score, c.desc_diff,
      c.desc_at_ort_diff, c.swaps, c.reordered, static_cast<long>(o.num_keypoints));
  EXPECT_GT(c.global_cos, 0.9999);
  EXPECT_LT(c.dense_diff, 1e-4);
  EXPECT_LT(c.desc_diff, 1e-4);
  EXPECT_LT(c.desc_at_ort_diff, 1e-4);
  EXPECT_LT(c.score_diff, 1e-5 * max_score);
}

// Global + dense only, and global + keypoints without descriptors or dense map.
TEST_F(OnnxExportTest, OutputSubsets) {
  ExportOptions o;
  o.height = 56;
  o.width = 56;
  o.batch = 1;
  o.num_keypoints = 0;
  ExportInfo info = ExportRimModelOnnx(model_, o, {}, dir_ + "/a.onnx");
  EXPECT_EQ(info.outputs, (std::vector<std::string>{"global", "dense"}));
  EXPECT_EQ(ReadOnnxFile(dir_ + "/a.onnx").op_counts.count("TopK"), 0u);
  o.num_keypoints = 10;
  o.dense = false;
  o.describe = false;
  info = ExportRimModelOnnx(model_, o, {}, dir_ + "/b.onnx");
  EXPECT_EQ(info.outputs, (std::vector<std::string>{"global", "keypoints", "scores"}));
  const OnnxFileInfo b = ReadOnnxFile(dir_ + "/b.onnx");
  EXPECT_EQ(b.outputs, info.outputs);
  EXPECT_EQ(b.op_counts.count("GridSample"), 0u);
  SKIP_WITHOUT_ORT();
  const at::Tensor x = FixedImages(1, 56, 56);
  auto ort = RunOrt(dir_ + "/a.onnx", {{"images", x}}, dir_);
  torch::NoGradGuard no_grad;
  EXPECT_GT(MinCosine(ort.at("global"), model_->forward(x, 0).global), 0.9999);
}

// The export docs point to scripts/onnx_example.js (not a copy of it), and it runs on an export.
TEST_F(OnnxExportTest, DocumentedExampleRuns) {
  const std::string docs = ReadFileToString(test::SourceDir() + "/docs/export.md");
  EXPECT_NE(docs.find("](../scripts/onnx_example.js)"), std::string::npos)
      << "docs/export.md must link the ONNX Runtime example scripts/onnx_example.js";
  SKIP_WITHOUT_ORT();
  ExportOptions o;
  o.height = o.width = 56;
  o.batch = 1;
  o.num_keypoints = 8;
  ExportRimModelOnnx(model_, o, {}, dir_ + "/rim.onnx");
  int status = 0;
  const std::string out =
      test::Shell("NODE_PATH=" + test::Quote(test::SourceDir() + "/.ort/node_modules") + " node " +
                      test::Quote(test::SourceDir() + "/scripts/onnx_example.js") + " " +
                      test::Quote(dir_ + "/rim.onnx"),
                  &status);
  ASSERT_EQ(status, 0) << out;
  const int64_t d = model_->config().retriever.aggregator.DescriptorDim();
  for (const std::string& line :
       {"global 1x" + std::to_string(d), std::string("dense 1x256x56x56"),
        std::string("keypoints 1x8x2"), std::string("scores 1x8"),
        std::string("descriptors 1x8x256"), std::string("best keypoint")}) {
    EXPECT_NE(out.find(line), std::string::npos) << line << " not in:\n" << out;
  }
}

// A SALAD that would meet fewer patches than clusters is refused by name.
TEST_F(OnnxExportTest, TooSmallForSaladIsRefused) {
  ExportOptions o;
  o.height = 28;
  o.width = 28;
  o.num_keypoints = 4;
  try {
    ExportRimModelOnnx(model_, o, {}, dir_ + "/small.onnx");
    ADD_FAILURE() << "expected rim::Error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("SALAD needs more local features than clusters"),
              std::string::npos)
        << e.what();
  }
  EXPECT_FALSE(fs::exists(dir_ + "/small.onnx"));
}

}  // namespace
}  // namespace rim::deploy
