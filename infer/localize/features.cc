#include "infer/localize/features.h"

#include <torch/torch.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <opencv2/core.hpp>
#include <opencv2/features2d.hpp>
#include <opencv2/imgproc.hpp>

#include <nlohmann/json.hpp>
#include <sstream>
#include <tuple>

#include "data/core/check.h"
#include "data/core/choices.h"
#include "infer/core/device.h"
#include "infer/core/image.h"
#include "infer/core/precision.h"
#include "infer/nets/dedode.h"
#include "infer/nets/dedode_files.h"
#include "infer/nets/dinov2.h"
#include "infer/nets/encode.h"
#include "infer/nets/keypoints.h"
#include "infer/nets/vpr_model.h"
#include "infer/weights/load.h"
#include "infer/weights/state_dict.h"

namespace rim::localize {

const std::vector<std::pair<std::string, LocalMethod>>& LocalMethodChoices() {
  static const std::vector<std::pair<std::string, LocalMethod>> choices = {
      {"sift", LocalMethod::kSift},
      {"separate", LocalMethod::kSeparate},
      {"rim", LocalMethod::kRim}};
  return choices;
}

std::string LocalMethodName(LocalMethod method) {
  return ChoiceName(LocalMethodChoices(), method, "LocalMethodName");
}

LocalMethod ParseLocalMethod(const std::string& name) {
  return ChoiceValue(LocalMethodChoices(), name, "the local-feature backend");
}

std::vector<LocalMethod> ParseLocalMethods(const std::string& list, const std::string& what) {
  std::vector<LocalMethod> methods;
  std::stringstream ss(list);
  for (std::string name; std::getline(ss, name, ',');) {
    const LocalMethod m = ChoiceValue(LocalMethodChoices(), name, what);
    RIM_CHECK(std::find(methods.begin(), methods.end(), m) == methods.end())
        << what << " names " << name << " twice";
    methods.push_back(m);
  }
  RIM_CHECK(!methods.empty()) << what << " names no backend";
  return methods;
}

void BackendOptions::Check() const {
  RIM_CHECK(height > 0 && width > 0 && height % 14 == 0 && width % 14 == 0)
      << "network input " << width << "x" << height << " must be positive multiples of 14";
  RIM_CHECK_GT(num_keypoints, 0) << "num_keypoints must be positive";
  RIM_CHECK(sift_ratio > 0 && sift_ratio <= 1)
      << "sift ratio must be in (0, 1], got " << sift_ratio;
  RIM_CHECK_GE(sift_max_side, 64) << "sift_max_side must be at least 64";
  RIM_CHECK(std::isfinite(refine_px) && refine_px >= 0 && refine_px <= kMaxRefinePx)
      << "refine radius must be in [0, " << kMaxRefinePx << "] network pixels, got " << refine_px;
  RIM_CHECK(separate_preset == "tiny" || separate_preset == "paper")
      << "unknown separate preset '" << separate_preset << "' (tiny or paper)";
  dual_softmax.Check();
}

at::Tensor NormalizedToPixels(const at::Tensor& normalized, int width, int height) {
  RIM_CHECK(normalized.dim() == 2 && normalized.size(1) == 2)
      << "keypoints must be (N, 2), got " << normalized.sizes();
  return nets::NormalizedToPixel(normalized, width, height, nets::PixelConvention::kCamera);
}

namespace {

at::Tensor ThumbnailDescriptor(const at::Tensor& rgb) {
  RIM_CHECK(rgb.dim() == 3 && rgb.size(0) == 3)
      << "thumbnail: needs a (3, H, W) image, got " << rgb.sizes();
  at::Tensor grey = rgb.to(torch::kCPU, torch::kFloat).mean(0, true).unsqueeze(0);
  at::Tensor small = torch::adaptive_avg_pool2d(grey, {16, 16}).reshape({-1});
  small = small - small.mean();
  return small / small.norm().clamp_min(1e-12);
}

MatchPairs RatioMutualMatch(const at::Tensor& a_in, const at::Tensor& b_in, double ratio,
                            bool mutual) {
  MatchPairs pairs;
  if (a_in.size(0) == 0 || b_in.size(0) == 0) return pairs;
  torch::NoGradGuard ng;
  const at::Tensor a = a_in.to(torch::kFloat), b = b_in.to(a.device(), torch::kFloat);
  at::Tensor d2 =
      (a.pow(2).sum(1, true) + b.pow(2).sum(1).unsqueeze(0) - 2 * a.matmul(b.t())).clamp_min(0);
  const int64_t k = std::min<int64_t>(2, b.size(0));
  auto [best, idx] = d2.topk(k, 1, /*largest=*/false);
  at::Tensor col_best = std::get<1>(d2.min(0));
  best = best.cpu();
  idx = idx.cpu();
  col_best = col_best.cpu();
  auto bs = best.accessor<float, 2>();
  auto is = idx.accessor<int64_t, 2>();
  auto cs = col_best.accessor<int64_t, 1>();
  for (int64_t i = 0; i < a.size(0); ++i) {
    const int64_t j = is[i][0];
    if (mutual && cs[j] != i) continue;
    if (k == 2 && ratio < 1 && !(std::sqrt(bs[i][0]) < ratio * std::sqrt(bs[i][1]))) continue;
    pairs.emplace_back(static_cast<int>(i), static_cast<int>(j));
  }
  return pairs;
}

}  // namespace

std::vector<Eigen::Vector2d> MatchedQueryPoints(const ImageFeatures& query,
                                                const at::Tensor& reference_descriptors,
                                                const MatchPairs& matches) {
  if (query.dense.defined() && !matches.empty())
    return RefineQueryPoints(query, reference_descriptors, matches, query.refine_px);
  std::vector<Eigen::Vector2d> out;
  out.reserve(matches.size());
  const at::Tensor k = query.keypoints.to(torch::kCPU, torch::kFloat).contiguous();
  const auto a = k.accessor<float, 2>();
  for (const auto& [qi, ri] : matches) out.emplace_back(a[qi][0], a[qi][1]);
  return out;
}

std::vector<Eigen::Vector2d> RefineQueryPoints(const ImageFeatures& q, const at::Tensor& ref,
                                               const MatchPairs& matches, double radius) {
  RIM_CHECK(q.dense.defined() && q.dense.dim() == 3 && q.dense.scalar_type() == torch::kFloat &&
            q.dense.is_contiguous() && q.dense.device().is_cpu())
      << "refinement needs the query's (h, w, C) float32 dense map on the CPU";
  const int64_t h = q.dense.size(0), w = q.dense.size(1), channels = q.dense.size(2);
  RIM_CHECK(ref.dim() == 2 && ref.size(1) == channels)
      << "refinement: reference descriptors " << ref.sizes() << " for a dense map of " << channels
      << " channels";
  RIM_CHECK(std::isfinite(radius) && radius > 0) << "refine radius must be positive";
  std::vector<Eigen::Vector2d> out;
  if (matches.empty()) return out;
  // Coarse search on whole map pixels within the radius, then the half-pixel neighbours of the
  // best, then a parabola through the half-pixel neighbours of that one.
  const int64_t reach = std::max<int64_t>(1, int64_t(std::floor(radius)));
  const at::Tensor kp_t = q.keypoints.to(torch::kCPU, torch::kFloat).contiguous();
  const at::Tensor ref_t = ref.to(torch::kCPU, torch::kFloat).contiguous();
  const auto kp = kp_t.accessor<float, 2>();
  const float* map = q.dense.data_ptr<float>();
  const float* refs = ref_t.data_ptr<float>();
  // Image pixels -> map pixel indices (centres at integers): x = u w / W - 0.5, the pure scaling
  // of NormalizedToPixels read with grid_sample's align_corners = false.
  const double to_map_x = double(w) / q.width, to_map_y = double(h) / q.height;
  // Cosine similarity of the bilinearly sampled map (border clamping) to a unit target.
  Eigen::VectorXf target(channels), v(channels);
  using Row = Eigen::Map<const Eigen::VectorXf>;
  auto cosine = [&](double x, double y) {
    x = std::clamp(x, 0.0, double(w - 1));
    y = std::clamp(y, 0.0, double(h - 1));
    const int64_t x0 = std::min<int64_t>(int64_t(x), w - 1),
                  y0 = std::min<int64_t>(int64_t(y), h - 1);
    const int64_t x1 = std::min(x0 + 1, w - 1), y1 = std::min(y0 + 1, h - 1);
    const float fx = float(x - double(x0)), fy = float(y - double(y0));
    const float w00 = (1 - fx) * (1 - fy), w01 = fx * (1 - fy), w10 = (1 - fx) * fy, w11 = fx * fy;
    auto at = [&](int64_t yy, int64_t xx) { return Row(map + (yy * w + xx) * channels, channels); };
    if (fx == 0 && fy == 0) {  // on a map pixel (keypoints sit on cell centres)
      v = at(y0, x0);
    } else if (fy == 0) {
      v.noalias() = w00 * at(y0, x0) + w01 * at(y0, x1);
    } else if (fx == 0) {
      v.noalias() = w00 * at(y0, x0) + w10 * at(y1, x0);
    } else {
      v.noalias() = w00 * at(y0, x0) + w01 * at(y0, x1) + w10 * at(y1, x0) + w11 * at(y1, x1);
    }
    const float norm = v.squaredNorm();
    return norm > 0 ? v.dot(target) / std::sqrt(norm) : -1.0f;
  };
  // Vertex of the parabola through (-1, a), (0, b), (1, c), in [-0.5, 0.5]; 0 when not a peak.
  auto vertex = [](double a, double b, double c) {
    const double d = a - 2 * b + c;
    return d < 0 ? std::clamp(0.5 * (a - c) / d, -0.5, 0.5) : 0.0;
  };
  out.reserve(matches.size());
  for (const auto& [qi, ri] : matches) {
    target = Row(refs + int64_t(ri) * channels, channels);
    const float tn = target.norm();
    if (tn > 0) target /= tn;
    const double cx = kp[qi][0] * to_map_x - 0.5, cy = kp[qi][1] * to_map_y - 0.5;
    // The offset (map pixels) of the best of a square of offsets around (bx, by).
    double bx = 0, by = 0, best = cosine(cx, cy);
    auto search = [&](double ox, double oy, int64_t n, double step) {
      double nx = ox, ny = oy;
      for (int64_t j = -n; j <= n; ++j) {
        for (int64_t i = -n; i <= n; ++i) {
          const double x = ox + double(i) * step, y = oy + double(j) * step;
          if ((i == 0 && j == 0) || std::abs(x) > radius || std::abs(y) > radius) continue;
          const double c = cosine(cx + x, cy + y);
          if (c > best) best = c, nx = x, ny = y;
        }
      }
      bx = nx, by = ny;
    };
    search(0, 0, reach, 1.0);
    search(bx, by, 1, kRefineStepPx);
    const double e = kRefineStepPx;
    double dx = bx + e * vertex(cosine(cx + bx - e, cy + by), best, cosine(cx + bx + e, cy + by));
    double dy = by + e * vertex(cosine(cx + bx, cy + by - e), best, cosine(cx + bx, cy + by + e));
    dx = std::clamp(dx, -radius, radius);
    dy = std::clamp(dy, -radius, radius);
    out.emplace_back(kp[qi][0] + dx / to_map_x, kp[qi][1] + dy / to_map_y);
  }
  return out;
}

MatchPairs DualSoftmaxPairs(const ImageFeatures& q, const retrieval::ViewFeatures& r,
                            const match::DualSoftmaxOptions& o) {
  MatchPairs pairs;
  if (q.descriptors.size(0) == 0 || r.descriptors.size(0) == 0) return pairs;
  const match::Matches m = match::DualSoftmaxMatch(
      q.descriptors.to(torch::kFloat), r.descriptors.to(q.descriptors.device(), torch::kFloat), o);
  if (m.size() == 0) return pairs;
  const at::Tensor idx = m.indices.cpu();
  auto a = idx.accessor<int64_t, 2>();
  for (int64_t k = 0; k < idx.size(0); ++k)
    pairs.emplace_back(static_cast<int>(a[k][1]), static_cast<int>(a[k][2]));
  return pairs;
}

namespace {

using Clock = std::chrono::steady_clock;

// The network input; adds the milliseconds it took to *preprocess_ms when given.
at::Tensor NetInput(const at::Tensor& rgb, int height, int width, const torch::Device& device,
                    double* preprocess_ms = nullptr) {
  const auto t0 = Clock::now();
  at::Tensor x = NormalizeImageNet(ResizeImage(rgb, height, width)).unsqueeze(0).to(device);
  if (preprocess_ms)
    *preprocess_ms += std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
  return x;
}

// Global descriptor source shared by the sift and separate backends.
class GlobalBranch {
 public:
  explicit GlobalBranch(const BackendOptions& o) : options_(o), device_(o.device) {
    if (!o.retriever.empty() || !o.retriever_model.empty()) {
      model_ = nets::BuildVprModel(o.retriever, o.retriever_model, o.seed);
      model_->to(device_);
      const weights::TensorMap state = weights::StateDict(*model_);
      fingerprint_ = retrieval::FingerprintTensors(state.items(), model_->config().ToJson().dump());
    }
  }
  bool has_model() const { return !model_.is_empty(); }
  at::Tensor Encode(const at::Tensor& rgb, double* preprocess_ms) {
    if (!has_model()) return ThumbnailDescriptor(rgb);
    torch::NoGradGuard ng;
    const at::Tensor x = NetInput(rgb, options_.height, options_.width, device_, preprocess_ms);
    AutocastGuard autocast(options_.precision, device_);
    return model_->forward(x)[0].to(torch::kCPU, torch::kFloat);
  }
  std::string Describe() const {
    if (!has_model()) return "thumbnail16";
    return "salad:" + fingerprint_ +
           (options_.precision == Precision::kFloat32 ? ""
                                                      : ":" + PrecisionName(options_.precision));
  }

 private:
  BackendOptions options_;
  AutocastCacheScope autocast_cache_{options_.precision};  // the weights cast once, not per query
  torch::Device device_;
  nets::VprModel model_{nullptr};
  std::string fingerprint_;
};

class SiftBackend : public FeatureBackend {
 public:
  explicit SiftBackend(const BackendOptions& o) : options_(o), global_(o) {
    sift_ = cv::SIFT::create(o.num_keypoints);
  }
  retrieval::IndexIdentity Identity() const override {
    nlohmann::json c = {{"kind", "sift"},
                        {"num_keypoints", options_.num_keypoints},
                        {"max_side", options_.sift_max_side},
                        {"global", global_.Describe()},
                        {"input", {options_.width, options_.height}}};
    return {"sift", retrieval::Fingerprint(c.dump()), c.dump()};
  }
  ImageFeatures Extract(const at::Tensor& rgb) override {
    ImageFeatures f;
    f.height = static_cast<int>(rgb.size(1));
    f.width = static_cast<int>(rgb.size(2));
    f.global = global_.Encode(rgb, &f.preprocess_ms);
    const auto t0 = Clock::now();
    at::Tensor grey = (rgb.to(torch::kCPU, torch::kFloat).mean(0) * 255.0)
                          .round()
                          .clamp(0, 255)
                          .to(torch::kByte)
                          .contiguous();
    cv::Mat img(f.height, f.width, CV_8UC1, grey.data_ptr<uint8_t>());
    double scale = 1.0;
    cv::Mat work = img;
    const int side = std::max(f.width, f.height);
    if (side > options_.sift_max_side) {
      scale = double(options_.sift_max_side) / side;
      cv::resize(img, work, cv::Size(), scale, scale, cv::INTER_AREA);
    }
    f.preprocess_ms += std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
    std::vector<cv::KeyPoint> kps;
    cv::Mat desc;
    sift_->detectAndCompute(work, cv::noArray(), kps, desc);
    const int64_t n = static_cast<int64_t>(kps.size());
    f.keypoints = torch::empty({n, 2}, torch::kFloat);
    f.scores = torch::empty({n}, torch::kFloat);
    auto k = f.keypoints.accessor<float, 2>();
    auto s = f.scores.accessor<float, 1>();
    for (int64_t i = 0; i < n; ++i) {
      // OpenCV puts pixel centres at integers; ours are at i + 0.5 (then undo the downscale).
      k[i][0] = static_cast<float>((kps[i].pt.x + 0.5) / scale);
      k[i][1] = static_cast<float>((kps[i].pt.y + 0.5) / scale);
      s[i] = kps[i].response;
    }
    f.descriptors = n > 0 ? torch::from_blob(desc.ptr<float>(), {n, 128}, torch::kFloat).clone()
                          : torch::empty({0, 128}, torch::kFloat);
    return f;
  }
  MatchPairs Match(const ImageFeatures& q, const retrieval::ViewFeatures& r) override {
    return RatioMutualMatch(q.descriptors, r.descriptors, options_.sift_ratio,
                            options_.sift_mutual);
  }

 private:
  BackendOptions options_;
  GlobalBranch global_;
  cv::Ptr<cv::SIFT> sift_;
};

class SeparateBackend : public FeatureBackend {
 public:
  explicit SeparateBackend(const BackendOptions& o) : options_(o), device_(o.device), global_(o) {
    RIM_CHECK(global_.has_model())
        << "backend 'separate' needs a SALAD retriever (--retriever or --retriever-model)";
    torch::manual_seed(o.seed);
    const bool tiny = o.separate_preset == "tiny";
    if (!o.detector.empty()) {
      detector_ = nets::LoadDedodeDetectorFile(o.detector);  // options from its metadata or shapes
    } else {
      nets::DedodeDetectorOptions det;
      if (tiny) {  // tiny random detector (tests, smoke runs)
        det.vgg_depth = 11;
        det.stages = nets::DedodeDetectorBStages();
      }
      detector_ = nets::DedodeDetector(det);
    }
    if (!o.descriptor.empty()) {
      // The official B or G file, or the descriptor of `rim train teacher` (its ViT inside).
      nets::DescriptorWithVit d = nets::LoadDedodeDescriptorFile(o.descriptor, o.dinov2);
      descriptor_ = d.descriptor;
      if (descriptor_->options().with_dinov2) {
        nets::DinoVisionTransformer vit = d.vit;
        if (!vit) {  // official G without its ViT-L weights: random ViT-L (benchmarks)
          vit = nets::DinoVisionTransformer(nets::DinoV2Config::ViTL14());
          nets::InitDinoV2Weights(vit);
        }
        vit->eval();
        vit->to(device_);
        nets::AttachDinov2(descriptor_, vit);
      }
    } else {
      nets::DedodeDescriptorOptions desc = nets::DedodeDescriptorBOptions();
      if (tiny) {
        desc.vgg_depth = 11;
      } else {
        desc = nets::DedodeDescriptorGOptions(1024);
      }
      descriptor_ = nets::DedodeDescriptor(desc);
      if (desc.with_dinov2) {
        nets::DinoVisionTransformer vit(nets::DinoV2Config::ViTL14());
        if (!o.dinov2.empty())
          Load(*vit, o.dinov2);
        else
          nets::InitDinoV2Weights(vit);
        vit->eval();
        vit->to(device_);
        nets::AttachDinov2(descriptor_, vit);
      }
    }
    detector_->eval();
    descriptor_->eval();
    nets::UseInferenceLayout(*detector_);
    nets::UseInferenceLayout(*descriptor_);
    detector_->to(device_);
    descriptor_->to(device_);
    const weights::TensorMap ds = weights::StateDict(*detector_),
                             es = weights::StateDict(*descriptor_);
    auto items = ds.items();
    items.insert(items.end(), es.items().begin(), es.items().end());
    fingerprint_ = retrieval::FingerprintTensors(items, global_.Describe() + "|" + o.dinov2);
  }
  retrieval::IndexIdentity Identity() const override {
    nlohmann::json c = {{"kind", "separate"},
                        {"num_keypoints", options_.num_keypoints},
                        {"global", global_.Describe()},
                        {"input", {options_.width, options_.height}},
                        {"detector", options_.detector},
                        {"descriptor", options_.descriptor},
                        {"preset", options_.separate_preset},
                        {"precision", PrecisionName(options_.precision)}};
    return {"separate", retrieval::Fingerprint(fingerprint_ + c.dump()), c.dump()};
  }
  ImageFeatures Extract(const at::Tensor& rgb) override {
    torch::NoGradGuard ng;
    ImageFeatures f;
    f.height = static_cast<int>(rgb.size(1));
    f.width = static_cast<int>(rgb.size(2));
    f.global = global_.Encode(rgb, &f.preprocess_ms);
    const at::Tensor x = NetInput(rgb, options_.height, options_.width, device_, &f.preprocess_ms);
    AutocastGuard autocast(options_.precision, device_);
    const nets::Detections d = detector_->Detect(x, options_.num_keypoints);
    const at::Tensor dense = descriptor_->forward(x);
    f.descriptors =
        nets::SampleDescriptors(dense, d.keypoints)[0].to(torch::kCPU, torch::kFloat).contiguous();
    if (options_.refine_px > 0) {
      f.dense = dense[0].to(torch::kCPU, torch::kFloat).permute({1, 2, 0}).contiguous();
      f.refine_px = options_.refine_px;
    }
    f.keypoints =
        NormalizedToPixels(d.keypoints[0].to(torch::kCPU, torch::kFloat), f.width, f.height)
            .contiguous();
    f.scores = d.confidence[0].to(torch::kCPU, torch::kFloat).contiguous();
    return f;
  }
  MatchPairs Match(const ImageFeatures& q, const retrieval::ViewFeatures& r) override {
    return DualSoftmaxPairs(q, r, options_.dual_softmax);
  }

 private:
  static void Load(torch::nn::Module& m, const std::string& path) {
    try {
      weights::LoadStateDict(m, weights::ExtractStateDict(weights::ReadTensorFile(path).tensors));
    } catch (const Error& e) {
      RIM_FAIL() << "cannot load " << path << ": " << e.what();
    }
  }
  BackendOptions options_;
  torch::Device device_;
  GlobalBranch global_;
  nets::DedodeDetector detector_{nullptr};
  nets::DedodeDescriptor descriptor_{nullptr};
  std::string fingerprint_;
};

}  // namespace

std::unique_ptr<FeatureBackend> MakeRimBackend(const BackendOptions& options);  // rim_backend.cc

std::unique_ptr<FeatureBackend> MakeBackend(const BackendOptions& options) {
  options.Check();
  if (options.kind == LocalMethod::kSift) return std::make_unique<SiftBackend>(options);
  if (options.kind == LocalMethod::kSeparate) return std::make_unique<SeparateBackend>(options);
  return MakeRimBackend(options);
}

}  // namespace rim::localize
