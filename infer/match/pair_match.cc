#include "infer/match/pair_match.h"

#include <torch/torch.h>

#include <filesystem>
#include <fmt/format.h>
#include <functional>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <spdlog/spdlog.h>

#include "data/core/check.h"
#include "data/core/fs.h"
#include "infer/core/device.h"
#include "infer/core/image.h"
#include "infer/nets/dedode_config.h"
#include "infer/nets/keypoints.h"
#include "infer/nets/rim_model.h"
#include "infer/weights/load.h"
#include "infer/weights/state_dict.h"

namespace rim::match {
namespace {

// Keypoints (1, N, 2) normalised, scores (1, N), descriptors (1, N, C) of one network input.
struct LocalFeatures {
  at::Tensor keypoints, scores, descriptors;
};
using Extractor = std::function<LocalFeatures(const at::Tensor& images)>;

weights::TensorMap ReadState(const std::string& path, const std::string& what) {
  try {
    return weights::ExtractStateDict(weights::ReadTensorFile(path).tensors);
  } catch (const Error& e) {
    RIM_FAIL() << "cannot read the " << what << " weights " << path << ": " << e.what();
  }
}

void Load(torch::nn::Module& module, const weights::TensorMap& state, const std::string& path,
          const std::string& what) {
  try {
    weights::LoadStateDict(module, state);
  } catch (const Error& e) {
    RIM_FAIL() << "cannot load the " << what << " from " << path << ": " << e.what();
  }
}

nets::DedodeDetector MakeDetector(const PairMatchOptions& o) {
  if (o.detector.empty()) {
    spdlog::warn("no --detector: the DeDoDe detector is randomly initialised ({} shapes)",
                 o.preset);
    torch::manual_seed(o.seed);
    return nets::DedodeDetector(o.preset == "tiny" ? nets::RimModelConfig::Tiny().detector
                                                   : nets::DedodeDetectorOptions{});
  }
  weights::TensorMap state = ReadState(o.detector, "detector");
  nets::DedodeDetector detector(nets::InferDedodeDetectorOptions(state));
  Load(*detector, state, o.detector, "detector");
  return detector;
}

nets::DedodeDescriptor MakeDescriptor(const PairMatchOptions& o, bool g) {
  nets::DedodeDescriptorOptions options;
  weights::TensorMap state;
  if (!o.weights.empty()) {
    state = ReadState(o.weights, "descriptor");
    options = nets::DedodeDescriptorOptionsFromStateDict(state);
    RIM_CHECK_EQ(options.with_dinov2, g)
        << o.weights << " is a DeDoDe descriptor " << (options.with_dinov2 ? "G" : "B")
        << " but --local is " << o.local;
  } else {
    spdlog::warn("no --weights: the DeDoDe descriptor is randomly initialised ({} shapes)",
                 o.preset);
    if (g) {
      options = o.preset == "tiny" ? nets::TinyDedodeDescriptorGOptions()
                                   : nets::DedodeDescriptorGOptions();
    } else {
      options = nets::DedodeDescriptorBOptions();
      if (o.preset == "tiny") options.vgg_depth = 11;
    }
  }
  torch::manual_seed(o.seed + 1);
  nets::DedodeDescriptor descriptor(options);
  if (!o.weights.empty()) Load(*descriptor, state, o.weights, "descriptor");
  if (g) {
    nets::DinoV2Config vit_config;
    weights::TensorMap vit_state;
    if (!o.dinov2.empty()) {
      vit_state = ReadState(o.dinov2, "DINOv2");
      vit_config = nets::InferDinoV2Config(vit_state);
    } else {
      spdlog::warn("no --dinov2: descriptor G's ViT is randomly initialised");
      vit_config = o.preset == "tiny" ? nets::DinoV2Config::Tiny() : nets::DinoV2Config::ViTL14();
    }
    nets::DinoVisionTransformer vit(vit_config);
    if (!o.dinov2.empty()) {
      Load(*vit, vit_state, o.dinov2, "DINOv2");
    } else {
      nets::InitDinoV2Weights(vit);
    }
    vit->eval();
    vit->to(o.device);
    nets::AttachDinov2(descriptor, vit);
  }
  return descriptor;
}

Extractor MakeExtractor(const PairMatchOptions& o) {
  const c10::Device device = o.device;
  const int64_t n = o.num_keypoints;
  if (o.local == "rim") {
    nets::RimModel model{nullptr};
    if (o.weights.empty()) {
      spdlog::warn("no --weights: the RIM model is randomly initialised ({} shapes)", o.preset);
      nets::RimModelSources sources;
      sources.preset = o.preset;
      sources.seed = o.seed;
      model = nets::BuildRimModel(sources);
    } else {
      RIM_CHECK(nets::IsRimModelFile(o.weights))
          << o.weights << " is not a RimModel file; assemble one from its parts with `rim export "
          << "--retriever R --student S --detector D --save-model rim.safetensors --out rim.pt`";
      model = nets::LoadRimModel(o.weights);
    }
    model->to(device);
    return [model, n](const at::Tensor& x) mutable {
      nets::RimOutput out = model->forward(x, n, true);
      return LocalFeatures{out.keypoints, out.scores, out.descriptors};
    };
  }
  const bool g = o.local == "dedode-g";
  nets::DedodeDetector detector = MakeDetector(o);
  nets::DedodeDescriptor descriptor = MakeDescriptor(o, g);
  detector->eval();
  descriptor->eval();
  nets::UseInferenceLayout(*detector);
  nets::UseInferenceLayout(*descriptor);
  detector->to(device);
  descriptor->to(device);
  return [detector, descriptor, n](const at::Tensor& x) mutable {
    nets::Detections d = detector->Detect(x, n);
    return LocalFeatures{d.keypoints, d.confidence, descriptor->Describe(x, d.keypoints)};
  };
}

cv::Mat ToBgr8(const at::Tensor& rgb) {
  at::Tensor hwc =
      (rgb.clamp(0, 1) * 255).round().to(torch::kUInt8).permute({1, 2, 0}).contiguous();
  cv::Mat mat(static_cast<int>(hwc.size(0)), static_cast<int>(hwc.size(1)), CV_8UC3,
              hwc.data_ptr<uint8_t>());
  cv::Mat bgr;
  cv::cvtColor(mat, bgr, cv::COLOR_RGB2BGR);
  return bgr;
}

}  // namespace

void PairMatchOptions::Check() const {
  RIM_CHECK(!image_a.empty() && !image_b.empty()) << "--image-a and --image-b are required";
  RIM_CHECK(!out.empty()) << "--out is required";
  RIM_CHECK(local == "dedode-b" || local == "dedode-g" || local == "rim")
      << "--local must be dedode-b, dedode-g or rim, got '" << local << "'";
  RIM_CHECK(matcher == "dual-softmax" || matcher == "mnn")
      << "--matcher must be dual-softmax or mnn, got '" << matcher << "'";
  RIM_CHECK(preset == "paper" || preset == "tiny")
      << "--preset must be paper or tiny, got '" << preset << "'";
  const int multiple = local == "dedode-b" ? 8 : 14;
  RIM_CHECK(height > 0 && width > 0 && height % multiple == 0 && width % multiple == 0)
      << "network size must be a positive multiple of " << multiple << " for --local " << local
      << ", got " << height << "x" << width;
  RIM_CHECK(num_keypoints > 0 && num_keypoints <= int64_t(height) * width)
      << "--num-keypoints must lie in 1.." << int64_t(height) * width << ", got " << num_keypoints;
  RIM_CHECK_GE(max_draw, 0) << "--max-draw must be >= 0";
  dual_softmax.Check();
}

PairMatchResult MatchImagePair(const PairMatchOptions& o) {
  o.Check();
  const at::Tensor rgb_a = ReadImageRgb(o.image_a);
  const at::Tensor rgb_b = ReadImageRgb(o.image_b);
  Extractor extract = MakeExtractor(o);
  const c10::Device device = o.device;
  c10::InferenceMode guard;
  auto run = [&](const at::Tensor& rgb) {
    at::Tensor x = NormalizeImageNet(ResizeImage(rgb, o.height, o.width)).unsqueeze(0);
    return extract(x.to(device));
  };
  LocalFeatures a = run(rgb_a), b = run(rgb_b);
  Matches m = o.matcher == "mnn" ? MutualNearestNeighbours(a.descriptors, b.descriptors)
                                 : DualSoftmaxMatch(a.descriptors, b.descriptors, o.dual_softmax);
  PairMatchResult r;
  r.height_a = static_cast<int>(rgb_a.size(1));
  r.width_a = static_cast<int>(rgb_a.size(2));
  r.height_b = static_cast<int>(rgb_b.size(1));
  r.width_b = static_cast<int>(rgb_b.size(2));
  r.keypoints_a = nets::NormalizedToPixel(a.keypoints[0].cpu(), r.width_a, r.height_a);
  r.keypoints_b = nets::NormalizedToPixel(b.keypoints[0].cpu(), r.width_b, r.height_b);
  r.scores_a = a.scores[0].cpu();
  r.scores_b = b.scores[0].cpu();
  if (m.size() > 0) {
    r.pairs = m.indices.slice(1, 1, 3).cpu().contiguous();
    r.match_scores = m.scores.cpu().to(torch::kFloat).contiguous();
  } else {
    r.pairs = torch::zeros({0, 2}, torch::kLong);
    r.match_scores = torch::zeros({0}, torch::kFloat);
  }
  return r;
}

void WritePairMatches(const PairMatchOptions& o, const PairMatchResult& r) {
  std::filesystem::create_directories(o.out);
  const int64_t k = r.pairs.size(0);
  auto pairs = r.pairs.accessor<int64_t, 2>();
  auto ka = r.keypoints_a.accessor<float, 2>();
  auto kb = r.keypoints_b.accessor<float, 2>();
  auto score = r.match_scores.accessor<float, 1>();

  std::string csv = "index,xa,ya,xb,yb,score\n";
  nlohmann::json rows = nlohmann::json::array();
  for (int64_t i = 0; i < k; ++i) {
    const int64_t ia = pairs[i][0], ib = pairs[i][1];
    csv += fmt::format("{},{:.2f},{:.2f},{:.2f},{:.2f},{:.6g}\n", i, ka[ia][0], ka[ia][1],
                       kb[ib][0], kb[ib][1], score[i]);
    rows.push_back({ka[ia][0], ka[ia][1], kb[ib][0], kb[ib][1], score[i]});
  }
  WriteFileAtomic(o.out + "/matches.csv", csv);
  nlohmann::json j = {
      {"image_a",
       {{"path", o.image_a},
        {"width", r.width_a},
        {"height", r.height_a},
        {"keypoints", r.keypoints_a.size(0)}}},
      {"image_b",
       {{"path", o.image_b},
        {"width", r.width_b},
        {"height", r.height_b},
        {"keypoints", r.keypoints_b.size(0)}}},
      {"local", o.local},
      {"weights", o.weights},
      {"network_size", {o.height, o.width}},
      {"matcher", o.matcher},
      {"dual_softmax",
       {{"normalize", o.dual_softmax.normalize},
        {"inv_temperature", o.dual_softmax.inv_temperature},
        {"threshold", o.dual_softmax.threshold}}},
      {"coordinates", "OpenCV pixels of the original images (pixel i's centre at i)"},
      {"columns", {"xa", "ya", "xb", "yb", "score"}},
      {"num_matches", k},
      {"matches", rows}};
  WriteFileAtomic(o.out + "/matches.json", j.dump(1));

  // Side by side, a left, b right; the highest-scoring max_draw matches.
  const at::Tensor rgb_a = ReadImageRgb(o.image_a), rgb_b = ReadImageRgb(o.image_b);
  cv::Mat a = ToBgr8(rgb_a), b = ToBgr8(rgb_b);
  cv::Mat canvas(std::max(a.rows, b.rows), a.cols + b.cols, CV_8UC3, cv::Scalar(0, 0, 0));
  a.copyTo(canvas(cv::Rect(0, 0, a.cols, a.rows)));
  b.copyTo(canvas(cv::Rect(a.cols, 0, b.cols, b.rows)));
  at::Tensor order = std::get<1>(r.match_scores.sort(0, /*descending=*/true));
  const int64_t drawn = o.max_draw > 0 ? std::min<int64_t>(k, o.max_draw) : k;
  const float top = k > 0 ? r.match_scores.max().item<float>() : 1.f;
  const int thickness = std::max(1, std::max(canvas.rows, canvas.cols) / 1000);
  auto to_point = [](float u, float v, int dx) { return cv::Point2f(u + dx, v); };
  for (int64_t rank = drawn - 1; rank >= 0; --rank) {
    const int64_t i = order[rank].item<int64_t>();
    const int64_t ia = pairs[i][0], ib = pairs[i][1];
    // Colour by score: red (low) to green (high), hue in OpenCV's 0..180 scale.
    const float t = top > 0 ? std::clamp(score[i] / top, 0.f, 1.f) : 1.f;
    cv::Mat hsv(1, 1, CV_8UC3, cv::Scalar(60.0 * t, 255, 255)), bgr;
    cv::cvtColor(hsv, bgr, cv::COLOR_HSV2BGR);
    const cv::Vec3b c = bgr.at<cv::Vec3b>(0, 0);
    const cv::Scalar color(c[0], c[1], c[2]);
    const cv::Point2f pa = to_point(ka[ia][0], ka[ia][1], 0);
    const cv::Point2f pb = to_point(kb[ib][0], kb[ib][1], a.cols);
    cv::line(canvas, pa, pb, color, thickness, cv::LINE_AA);
    cv::circle(canvas, pa, 2 * thickness, color, -1, cv::LINE_AA);
    cv::circle(canvas, pb, 2 * thickness, color, -1, cv::LINE_AA);
  }
  cv::putText(canvas, fmt::format("{}: {} matches ({} drawn)", o.local, k, drawn),
              cv::Point(10, 25), cv::FONT_HERSHEY_SIMPLEX, 0.7, cv::Scalar(255, 255, 255), 2);
  std::vector<uchar> png;
  RIM_CHECK(cv::imencode(".png", canvas, png)) << "cannot encode the match picture";
  WriteFileAtomic(o.out + "/matches.png", std::string(png.begin(), png.end()));
}

}  // namespace rim::match
