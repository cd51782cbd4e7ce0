#include "train/teacher.h"

#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <spdlog/spdlog.h>
#include <torch/torch.h>

#include <algorithm>
#include <chrono>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <numeric>
#include <optional>
#include <random>

#include "data/core/check.h"
#include "data/core/progress.h"
#include "data/core/random.h"
#include "infer/core/device.h"
#include "infer/core/image.h"
#include "infer/match/matchers.h"
#include "infer/nets/dedode_config.h"
#include "infer/nets/dedode_files.h"
#include "infer/nets/rim_model.h"
#include "infer/nets/vpr_model.h"
#include "infer/weights/load.h"
#include "infer/weights/safetensors.h"
#include "infer/weights/state_dict.h"
#include "train/common.h"
#include "train/loop.h"

namespace rim::train {
namespace fs = std::filesystem;
using weights::TensorMap;

namespace {

nlohmann::json ParseConfig(const std::map<std::string, std::string>& meta,
                           const std::string& path) {
  auto it = meta.find("config");
  if (it == meta.end()) return nlohmann::json();
  try {
    return nlohmann::json::parse(it->second);
  } catch (const nlohmann::json::exception& e) {
    RIM_FAIL() << path << ": malformed config metadata: " << e.what();
  }
}

nets::DinoVisionTransformer FrozenVit(const nets::DinoV2Config& config, const TensorMap* state) {
  nets::DinoVisionTransformer vit(config);
  if (state) {
    weights::LoadStateDict(*vit, *state);
  } else {
    nets::InitDinoV2Weights(vit);
  }
  vit->eval();
  for (auto& p : vit->parameters()) p.set_requires_grad(false);
  return vit;
}

// What training and validation need of one image at the network resolution.
struct ViewData {
  at::Tensor image;   // (3, H, W) ImageNet-normalised
  at::Tensor tokens;  // (C, H/14, W/14) frozen-ViT patch tokens (undefined without the cache)
  ViewGeometry geometry;
  cv::Mat grey;                          // 8-bit, H x W (Shi-Tomasi corners)
  std::vector<Eigen::Vector2d> corners;  // detector_targets corners, pixel centres
};

std::vector<Eigen::Vector2d> Corners(const cv::Mat& grey, int count) {
  std::vector<cv::Point2f> pts;
  cv::goodFeaturesToTrack(grey, pts, count, 0.01, 2.0);
  std::vector<Eigen::Vector2d> out;
  // OpenCV's pixel (c, r) has its centre at integer coordinates; ours at (c + 0.5, r + 0.5).
  for (const auto& p : pts)
    out.emplace_back(std::floor(p.x + 0.5) + 0.5, std::floor(p.y + 0.5) + 0.5);
  return out;
}

int64_t FlatIndex(const Eigen::Vector2d& uv, int w, int h) {
  const int c = std::clamp(static_cast<int>(uv.x()), 0, w - 1),
            r = std::clamp(static_cast<int>(uv.y()), 0, h - 1);
  return static_cast<int64_t>(r) * w + c;
}

// Pixel coordinates (N, 2) -> normalised (1, N, 2) keypoints (pixel centres at i + 0.5).
at::Tensor Normalised(const std::vector<Eigen::Vector2d>& uv, int w, int h) {
  std::vector<float> v;
  v.reserve(uv.size() * 2);
  for (const auto& p : uv) {
    v.push_back(static_cast<float>(2 * p.x() / w - 1));
    v.push_back(static_cast<float>(2 * p.y() / h - 1));
  }
  return torch::tensor(v, torch::kFloat).reshape({1, static_cast<int64_t>(uv.size()), 2});
}

std::vector<Eigen::Vector2d> ToPixels(const at::Tensor& keypoints, int w, int h) {
  const at::Tensor k = keypoints.to(torch::kCPU).to(torch::kDouble).contiguous();
  const double* p = k.data_ptr<double>();
  std::vector<Eigen::Vector2d> out(static_cast<size_t>(k.size(0)));
  for (size_t i = 0; i < out.size(); ++i)
    out[i] = {(p[2 * i] + 1) * w / 2, (p[2 * i + 1] + 1) * h / 2};
  return out;
}

// Keypoints of one pair for the descriptor loss.
struct PairSample {
  std::vector<Eigen::Vector2d> kp_a, kp_b;
  int64_t matched = 0;  // the first `matched` of each list correspond
};

PairSample SampleKeypoints(const ViewData& a, const ViewData& b, const TeacherOptions& o,
                           std::mt19937_64& rng) {
  const Correspondences c = ComputeCorrespondences(a.geometry, b.geometry, o.geometry);
  PairSample s;
  const int k = o.num_keypoints;
  const int64_t want = std::lround(k * o.match_fraction);
  std::vector<size_t> idx(c.size());
  std::iota(idx.begin(), idx.end(), 0);
  std::shuffle(idx.begin(), idx.end(), rng);
  s.matched = std::min<int64_t>(want, static_cast<int64_t>(idx.size()));
  for (int64_t i = 0; i < s.matched; ++i) {
    s.kp_a.push_back(c.uv_a[idx[i]].cast<double>());
    s.kp_b.push_back(c.uv_b[idx[i]].cast<double>());
  }
  // Distractors: uniform pixel centres at least exclusion_px from the matched keypoints.
  auto fill = [&](std::vector<Eigen::Vector2d>& kps, int w, int h) {
    std::vector<uint8_t> blocked(static_cast<size_t>(w) * h, 0);
    const int r = static_cast<int>(std::ceil(o.exclusion_px));
    for (int64_t i = 0; i < s.matched; ++i) {
      const Eigen::Vector2d& p = kps[i];
      for (int y = static_cast<int>(p.y()) - r; y <= static_cast<int>(p.y()) + r; ++y)
        for (int x = static_cast<int>(p.x()) - r; x <= static_cast<int>(p.x()) + r; ++x)
          if (x >= 0 && y >= 0 && x < w && y < h &&
              (Eigen::Vector2d(x + 0.5, y + 0.5) - p).norm() < o.exclusion_px)
            blocked[static_cast<size_t>(y) * w + x] = 1;
    }
    std::uniform_int_distribution<int> ux(0, w - 1), uy(0, h - 1);
    for (int tries = 0; static_cast<int>(kps.size()) < k && tries < 20 * k; ++tries) {
      const int x = ux(rng), y = uy(rng);
      if (blocked[static_cast<size_t>(y) * w + x]) continue;
      blocked[static_cast<size_t>(y) * w + x] = 1;
      kps.emplace_back(x + 0.5, y + 0.5);
    }
  };
  fill(s.kp_a, a.geometry.width(), a.geometry.height());
  fill(s.kp_b, b.geometry.width(), b.geometry.height());
  return s;
}

// 3D-consistent corner targets (flat pixel indices) of a pair.
std::pair<std::vector<int64_t>, std::vector<int64_t>> DetectorTargets(const ViewData& a,
                                                                      const ViewData& b,
                                                                      const TeacherOptions& o) {
  std::vector<Eigen::Vector2d> warped;
  const auto visible = WarpPoints(a.geometry, b.geometry, a.corners, &warped, o.geometry);
  std::vector<int64_t> ta, tb;
  std::vector<uint8_t> used(b.corners.size(), 0);
  for (size_t i = 0; i < a.corners.size(); ++i) {
    if (!visible[i]) continue;
    double best = o.target_radius_px;
    int j_best = -1;
    for (size_t j = 0; j < b.corners.size(); ++j) {
      const double d = (b.corners[j] - warped[i]).norm();
      if (d <= best) best = d, j_best = static_cast<int>(j);
    }
    if (j_best < 0 || used[j_best]) continue;
    used[j_best] = 1;
    ta.push_back(FlatIndex(a.corners[i], a.geometry.width(), a.geometry.height()));
    tb.push_back(FlatIndex(b.corners[j_best], b.geometry.width(), b.geometry.height()));
  }
  return {ta, tb};
}

class TeacherData {
 public:
  TeacherData(TeacherModels& m, const TeacherOptions& o) : m_(m), o_(o), device_(o.device) {}

  // Loads every image of the pairs once (image, geometry, corners, cached ViT tokens).
  void Add(const std::vector<TeacherPair>& pairs) {
    std::vector<std::pair<std::string, std::string>> todo;
    for (const auto& p : pairs) {
      for (const auto& v :
           {std::make_pair(p.image_a, p.coords_a), std::make_pair(p.image_b, p.coords_b)}) {
        if (!views_.count(v.first) && std::find(todo.begin(), todo.end(), v) == todo.end())
          todo.push_back(v);
      }
    }
    if (todo.empty()) return;
    const auto t0 = std::chrono::steady_clock::now();
    ProgressBar bar("teacher data", static_cast<int64_t>(todo.size()), o_.progress);
    torch::NoGradGuard ng;
    for (const auto& [image, coords] : todo) {
      ViewData v;
      v.image = LoadNetworkImage(image, o_.height, o_.width);
      const CoordinateMap map = CoordinateMap::Read(coords);
      v.geometry = ViewGeometry::FromCoordinateMap(map, o_.width, o_.height);
      cv::Mat bgr = cv::imread(image, cv::IMREAD_COLOR);
      RIM_CHECK(!bgr.empty()) << "cannot read image '" << image << "'";
      cv::Mat small;
      cv::resize(bgr, small, cv::Size(o_.width, o_.height), 0, 0, cv::INTER_AREA);
      cv::cvtColor(small, v.grey, cv::COLOR_BGR2GRAY);
      v.corners = Corners(v.grey, o_.detector_targets);
      if (o_.cache_tokens) {
        v.tokens = m_.descriptor->PatchTokens(v.image.unsqueeze(0).to(device_))[0]
                       .to(torch::kCPU)
                       .to(torch::kHalf);
      }
      views_.emplace(image, std::move(v));
      bar.Update(1);
    }
    bar.Finish();
    cache_seconds_ += Seconds(t0);
  }
  const ViewData& At(const std::string& image) const { return views_.at(image); }
  double cache_seconds() const { return cache_seconds_; }

  // Stacked images (B, 3, H, W) and tokens (B, C, h, w) (computed when not cached).
  std::pair<at::Tensor, at::Tensor> Batch(const std::vector<std::string>& images) const {
    std::vector<at::Tensor> x, t;
    for (const auto& n : images) {
      x.push_back(At(n).image);
      if (o_.cache_tokens) t.push_back(At(n).tokens);
    }
    at::Tensor xs = torch::stack(x).to(device_);
    at::Tensor ts = o_.cache_tokens ? torch::stack(t).to(device_).to(torch::kFloat)
                                    : m_.descriptor->PatchTokens(xs);
    return {xs, ts};
  }

 private:
  TeacherModels& m_;
  const TeacherOptions& o_;
  c10::Device device_;
  std::map<std::string, ViewData> views_;
  double cache_seconds_ = 0;
};

// Dense descriptors with the VGG stream frozen (no graph) or training.
at::Tensor Describe(nets::DedodeDescriptor& d, const at::Tensor& x, const at::Tensor& tokens,
                    bool train_vgg) {
  std::vector<at::Tensor> feats;
  if (train_vgg) {
    feats = d->vgg()->forward(x);
  } else {
    torch::NoGradGuard ng;
    feats = d->vgg()->forward(x);
  }
  return d->Decode(feats, tokens);
}

TeacherMetrics Evaluate(TeacherModels& m, TeacherData& data, const std::vector<TeacherPair>& pairs,
                        const TeacherOptions& o) {
  TeacherMetrics r;
  if (pairs.empty()) return r;
  torch::NoGradGuard ng;
  const bool desc_training = m.descriptor->is_training(), det_training = m.detector->is_training();
  m.descriptor->eval();
  m.detector->eval();
  int64_t correct = 0, matches = 0, rep_hit = 0, rep_vis = 0, c_hit = 0, c_vis = 0;
  auto repeat = [&](const ViewData& a, const ViewData& b, const std::vector<Eigen::Vector2d>& ka,
                    const std::vector<Eigen::Vector2d>& kb, int64_t* hit, int64_t* vis) {
    std::vector<Eigen::Vector2d> w;
    const auto visible = WarpPoints(a.geometry, b.geometry, ka, &w, o.geometry);
    for (size_t i = 0; i < ka.size(); ++i) {
      if (!visible[i]) continue;
      ++*vis;
      for (const auto& q : kb) {
        if ((q - w[i]).norm() <= o.val_threshold_px) {
          ++*hit;
          break;
        }
      }
    }
  };
  const int w = o.width, h = o.height;
  for (const TeacherPair& p : pairs) {
    const ViewData &a = data.At(p.image_a), &b = data.At(p.image_b);
    auto [x, tokens] = data.Batch({p.image_a, p.image_b});
    const nets::Detections det =
        m.detector->DetectFromLogits(m.detector->forward(x), o.val_keypoints);
    const at::Tensor dense = m.descriptor->Decode(m.descriptor->vgg()->forward(x), tokens);
    const at::Tensor desc = nets::SampleDescriptors(dense, det.keypoints);  // (2, N, C)
    const auto ka = ToPixels(det.keypoints[0], w, h), kb = ToPixels(det.keypoints[1], w, h);
    repeat(a, b, ka, kb, &rep_hit, &rep_vis);
    repeat(b, a, kb, ka, &rep_hit, &rep_vis);
    const auto ca = Corners(a.grey, o.val_keypoints), cb = Corners(b.grey, o.val_keypoints);
    repeat(a, b, ca, cb, &c_hit, &c_vis);
    repeat(b, a, cb, ca, &c_hit, &c_vis);
    const match::Matches mm = match::MutualNearestNeighbours(desc[0], desc[1]);
    std::vector<Eigen::Vector2d> warped;
    const auto visible = WarpPoints(a.geometry, b.geometry, ka, &warped, o.geometry);
    const at::Tensor idx = mm.indices.to(torch::kCPU);
    for (int64_t k = 0; k < mm.size(); ++k) {
      const int64_t i = idx[k][1].item<int64_t>(), j = idx[k][2].item<int64_t>();
      ++matches;
      if (visible[static_cast<size_t>(i)] &&
          (warped[static_cast<size_t>(i)] - kb[static_cast<size_t>(j)]).norm() <=
              o.val_threshold_px)
        ++correct;
    }
  }
  r.pairs = static_cast<int64_t>(pairs.size());
  r.precision = matches > 0 ? static_cast<double>(correct) / matches : 0.0;
  r.repeatability = rep_vis > 0 ? static_cast<double>(rep_hit) / rep_vis : 0.0;
  r.corner_repeatability = c_vis > 0 ? static_cast<double>(c_hit) / c_vis : 0.0;
  r.matches = static_cast<double>(matches) / r.pairs;
  r.correct = static_cast<double>(correct) / r.pairs;
  if (desc_training) m.descriptor->train();
  if (det_training) m.detector->train();
  return r;
}

// Trainable parameters by checkpoint name ("descriptor.<key>", "detector.<key>").
std::vector<std::pair<std::string, at::Tensor>> SetTrainable(TeacherModels& m,
                                                             const TeacherOptions& o) {
  std::vector<std::pair<std::string, at::Tensor>> out;
  auto visit = [&](torch::nn::Module& module, const std::string& prefix, bool enabled) {
    for (auto& p : module.named_parameters()) {
      const bool vgg = StartsWith(p.key(), "encoder.");
      const bool train = enabled && (o.train_vgg || !vgg);
      p.value().set_requires_grad(train);
      if (train) out.emplace_back(prefix + p.key(), p.value());
    }
  };
  visit(*m.descriptor, "descriptor.", o.train_descriptor);
  visit(*m.detector, "detector.", o.train_detector);
  for (auto& p : m.vit->parameters()) p.set_requires_grad(false);
  return out;
}

void SetTrainMode(TeacherModels& m, const TeacherOptions& o) {
  m.descriptor->train(o.train_descriptor);
  m.detector->train(o.train_detector);
  if (!o.train_vgg) {
    m.descriptor->vgg()->eval();
    m.detector->encoder()->eval();
  }
  m.vit->eval();
}

nlohmann::json OptionsJson(const TeacherOptions& o) {
  return {{"lr", o.lr},
          {"weight_decay", o.weight_decay},
          {"batch", o.batch},
          {"epochs", o.epochs},
          {"seed", o.seed},
          {"height", o.height},
          {"width", o.width},
          {"num_keypoints", o.num_keypoints},
          {"match_fraction", o.match_fraction},
          {"inv_temperature", o.dual_softmax.inv_temperature},
          {"detector_targets", o.detector_targets},
          {"target_radius_px", o.target_radius_px},
          {"detector_weight", o.detector_weight},
          {"train_descriptor", o.train_descriptor},
          {"vgg_lr_factor", o.vgg_lr_factor},
          {"train_detector", o.train_detector},
          {"train_vgg", o.train_vgg},
          {"max_steps", o.max_steps}};
}

nlohmann::json MetricsJson(const TeacherMetrics& m) {
  nlohmann::json j = nlohmann::json::object();
  for (const auto& [k, v] : m.ToMap()) j[k] = v;
  return j;
}
TeacherMetrics MetricsFromJson(const nlohmann::json& j) {
  TeacherMetrics m;
  m.precision = j.value("precision", 0.0);
  m.repeatability = j.value("repeatability", 0.0);
  m.corner_repeatability = j.value("corner_repeatability", 0.0);
  m.matches = j.value("matches", 0.0);
  m.correct = j.value("correct", 0.0);
  m.pairs = static_cast<int64_t>(j.value("pairs", 0.0));
  return m;
}

}  // namespace

// ---------------------------------------------------------------------------------------------
nets::DedodeDetectorOptions TinyDedodeDetectorOptions() {
  return nets::RimModelConfig::Tiny().detector;
}

TeacherModels MakeTeacherModels(const std::string& preset, uint64_t seed) {
  RIM_CHECK(preset == "tiny" || preset == "paper")
      << "teacher preset must be tiny or paper, got '" << preset << "'";
  torch::manual_seed(seed);
  TeacherModels m;
  const bool tiny = preset == "tiny";
  m.vit = FrozenVit(tiny ? nets::DinoV2Config::Tiny() : nets::DinoV2Config::ViTL14(), nullptr);
  const int64_t dim = m.vit->config().embed_dim;
  m.descriptor = nets::DedodeDescriptor(tiny ? nets::TinyDedodeDescriptorGOptions(dim)
                                             : nets::DedodeDescriptorGOptions(dim));
  nets::AttachDinov2(m.descriptor, m.vit);
  m.detector =
      nets::DedodeDetector(tiny ? TinyDedodeDetectorOptions() : nets::DedodeDetectorOptions{});
  return m;
}

TeacherModels LoadTeacherModels(const std::string& preset, uint64_t seed,
                                const std::string& descriptor, const std::string& dinov2,
                                const std::string& detector) {
  if (descriptor.empty() && dinov2.empty() && detector.empty())
    return MakeTeacherModels(preset, seed);
  RIM_CHECK(preset == "tiny" || preset == "paper")
      << "teacher preset must be tiny or paper, got '" << preset << "'";
  const bool tiny = preset == "tiny";
  torch::manual_seed(seed);
  TeacherModels m;
  // The descriptor file (official .pth: options from its shapes; ours: config metadata, ViT
  // inside).
  TensorMap desc_state, vit_state;
  std::optional<nets::DedodeDescriptorOptions> desc_options;
  std::optional<nets::DinoV2Config> vit_config;
  if (!descriptor.empty()) {
    weights::TensorFile f = weights::ReadTensorFile(descriptor);
    const TensorMap state = weights::ExtractStateDict(f.tensors);
    vit_state = state.WithPrefixStripped("dinov2.");
    desc_state = WithoutPrefix(state, "dinov2.");
    const nlohmann::json j = ParseConfig(f.metadata, descriptor);
    if (j.is_object() && j.contains("descriptor")) {
      desc_options = nets::DedodeDescriptorOptionsFromJson(j.at("descriptor"));
      if (j.contains("dinov2")) vit_config = nets::DinoV2Config::FromJson(j.at("dinov2"));
    } else if (j.is_object()) {
      desc_options = nets::DedodeDescriptorOptionsFromJson(j);
    } else {
      desc_options = nets::DedodeDescriptorOptionsFromStateDict(desc_state);
    }
    RIM_CHECK(desc_options->with_dinov2)
        << descriptor << ": the teacher descriptor must be DeDoDe-G (with DINOv2)";
  }
  if (!dinov2.empty()) {
    weights::TensorFile v = weights::ReadTensorFile(dinov2);
    vit_state = weights::ExtractStateDict(v.tensors);
    if (vit_state.Contains("dinov2.cls_token")) vit_state = vit_state.WithPrefixStripped("dinov2.");
    const nlohmann::json j = ParseConfig(v.metadata, dinov2);
    vit_config.reset();
    if (j.is_object())
      vit_config = nets::DinoV2Config::FromJson(j.contains("dinov2") ? j.at("dinov2") : j);
  }
  if (!vit_state.empty()) {
    m.vit = FrozenVit(vit_config ? *vit_config : nets::InferDinoV2Config(vit_state), &vit_state);
  } else {
    RIM_CHECK(descriptor.empty() || tiny)
        << descriptor << " holds no DINOv2: give its weights (--dinov2 dinov2_vitl14_pretrain.pth)";
    m.vit = FrozenVit(tiny ? nets::DinoV2Config::Tiny() : nets::DinoV2Config::ViTL14(), nullptr);
  }
  const int64_t dim = m.vit->config().embed_dim;
  if (desc_options) {
    m.descriptor = nets::DedodeDescriptor(*desc_options);
    weights::LoadStateDict(*m.descriptor, desc_state);
  } else {
    m.descriptor = nets::DedodeDescriptor(tiny ? nets::TinyDedodeDescriptorGOptions(dim)
                                               : nets::DedodeDescriptorGOptions(dim));
  }
  nets::AttachDinov2(m.descriptor, m.vit);
  if (!detector.empty()) {
    weights::TensorFile f = weights::ReadTensorFile(detector);
    const TensorMap state = weights::ExtractStateDict(f.tensors);
    const nlohmann::json j = ParseConfig(f.metadata, detector);
    m.detector = nets::DedodeDetector(j.is_object() ? nets::DedodeDetectorOptionsFromJson(j)
                                                    : nets::InferDedodeDetectorOptions(state));
    weights::LoadStateDict(*m.detector, state);
  } else {
    m.detector =
        nets::DedodeDetector(tiny ? TinyDedodeDetectorOptions() : nets::DedodeDetectorOptions{});
  }
  return m;
}

void SaveTeacherDescriptor(const std::string& path, const TeacherModels& m,
                           const std::map<std::string, std::string>& extra_metadata) {
  TensorMap out = weights::StateDict(*m.descriptor);
  const TensorMap vit = weights::StateDict(*m.vit);
  for (const auto& [k, t] : vit.items()) out.Set("dinov2." + k, t);
  std::map<std::string, std::string> meta = extra_metadata;
  meta["model"] = "dedode.descriptor_g";
  meta["config"] =
      nlohmann::json{{"descriptor", nets::DedodeDescriptorOptionsToJson(m.descriptor->options())},
                     {"dinov2", m.vit->config().ToJson()}}
          .dump();
  weights::WriteSafetensors(path, out, meta);
}

void SaveTeacherDetector(const std::string& path, const TeacherModels& m,
                         const std::map<std::string, std::string>& extra_metadata) {
  std::map<std::string, std::string> meta = extra_metadata;
  meta["model"] = "dedode.detector";
  meta["config"] = nets::DedodeDetectorOptionsToJson(m.detector->options()).dump();
  weights::WriteSafetensors(path, weights::StateDict(*m.detector), meta);
}

nets::DedodeDetector LoadTeacherDetector(const std::string& path) {
  return nets::LoadDedodeDetectorFile(path);
}

void TeacherOptions::Check() const {
  TrainOptions::Check();
  RIM_CHECK_GE(num_keypoints, 2) << "num_keypoints must be >= 2";
  RIM_CHECK(match_fraction > 0 && match_fraction <= 1)
      << "match_fraction must be in (0, 1], got " << match_fraction;
  RIM_CHECK(exclusion_px >= 0 && target_radius_px > 0 && val_threshold_px > 0)
      << "pixel radii must be positive";
  RIM_CHECK(detector_targets > 0 && val_keypoints > 0)
      << "detector_targets and val_keypoints must be positive";
  RIM_CHECK_GE(detector_weight, 0) << "detector_weight must be >= 0";
  RIM_CHECK_GE(vgg_lr_factor, 0) << "vgg_lr_factor must be >= 0";
  RIM_CHECK(train_descriptor || train_detector)
      << "nothing to train (train_descriptor and train_detector both off)";
  dual_softmax.Check();
  geometry.Check();
}

std::vector<TeacherPair> TeacherPairsFromRows(const std::vector<PairRow>& rows) {
  std::vector<TeacherPair> out;
  for (const PairRow& r : rows) out.push_back({r.image_a, r.coords_a, r.image_b, r.coords_b});
  return out;
}

std::map<std::string, double> TeacherMetrics::ToMap() const {
  return {{"precision", precision},
          {"repeatability", repeatability},
          {"corner_repeatability", corner_repeatability},
          {"matches", matches},
          {"correct", correct},
          {"pairs", static_cast<double>(pairs)}};
}

TeacherMetrics EvaluateTeacher(TeacherModels& models, const std::vector<TeacherPair>& pairs,
                               const TeacherOptions& o) {
  TeacherData data(models, o);
  data.Add(pairs);
  return Evaluate(models, data, pairs, o);
}

TeacherReport TrainTeacher(TeacherModels& m, const std::vector<TeacherPair>& pairs,
                           const std::vector<TeacherPair>& val_pairs, const TeacherOptions& o) {
  o.Check();
  RIM_CHECK(!pairs.empty()) << "teacher training needs pairs, got none";
  RIM_CHECK(m.descriptor && m.vit && m.detector && m.descriptor->has_dinov2())
      << "teacher models incomplete";
  const c10::Device device = o.device;
  m.descriptor->to(device);
  m.vit->to(device);
  m.detector->to(device);
  TeacherReport report;
  const auto named = SetTrainable(m, o);
  RIM_CHECK(!named.empty()) << "teacher: nothing to train";
  std::vector<at::Tensor> decoder_params, vgg_params;
  for (const auto& [k, p] : named) {
    (k.find(".encoder.") != std::string::npos ? vgg_params : decoder_params).push_back(p);
  }
  std::vector<torch::optim::OptimizerParamGroup> groups;
  std::vector<double> base_lr;
  if (!decoder_params.empty()) {
    groups.emplace_back(decoder_params,
                        std::make_unique<torch::optim::AdamWOptions>(
                            torch::optim::AdamWOptions(o.lr).weight_decay(o.weight_decay)));
    base_lr.push_back(o.lr);
  }
  if (!vgg_params.empty()) {
    const double lr = o.lr * o.vgg_lr_factor;
    groups.emplace_back(vgg_params,
                        std::make_unique<torch::optim::AdamWOptions>(
                            torch::optim::AdamWOptions(lr).weight_decay(o.weight_decay)));
    base_lr.push_back(lr);
  }
  torch::optim::AdamW opt(groups, torch::optim::AdamWOptions(o.lr).weight_decay(o.weight_decay));

  const int64_t per_epoch = (static_cast<int64_t>(pairs.size()) + o.batch - 1) / o.batch;
  const int64_t total =
      o.max_steps > 0 ? std::min<int64_t>(o.max_steps, per_epoch * o.epochs) : per_epoch * o.epochs;
  // The seeded order of all epochs.
  std::vector<size_t> order;
  {
    std::mt19937_64 rng(o.seed);
    for (int e = 0; e < o.epochs; ++e) {
      std::vector<size_t> ep(pairs.size());
      std::iota(ep.begin(), ep.end(), 0);
      std::shuffle(ep.begin(), ep.end(), rng);
      order.insert(order.end(), ep.begin(), ep.end());
    }
  }

  bool have_before = false;
  LoopOptions lo = LoopOptionsFrom(o, "teacher", total);
  lo.base_lr = base_lr;  // one per parameter group (decoders, VGG streams)
  if (!val_pairs.empty()) lo.validate_at = ValidateEvery(o.validate_every, total);
  lo.wrong_stage = [](const std::string& path, const std::string&) {
    return path + ": not a teacher checkpoint";
  };
  std::unique_ptr<TeacherData> data_ptr;
  Loop loop(lo, opt, named);
  LoopHooks& hooks = loop.hooks;
  hooks.load_state = [&](const weights::SafetensorsFile& ck) {
    weights::LoadStateDict(*m.descriptor, ck.tensors.WithPrefixStripped("descriptor."));
    weights::LoadStateDict(*m.detector, ck.tensors.WithPrefixStripped("detector."));
    weights::LoadStateDict(*m.vit, ck.tensors.WithPrefixStripped("dinov2."));
  };
  hooks.load_extra = [&](const weights::SafetensorsFile& ck) {
    if (ck.metadata.count("before")) {
      report.before = MetricsFromJson(nlohmann::json::parse(ck.metadata.at("before")));
      have_before = true;
    }
  };
  hooks.save_state = [&](TensorMap& out, std::map<std::string, std::string>& meta) {
    out = weights::StateDict(*m.descriptor).WithPrefixAdded("descriptor.");
    const TensorMap detector_state = weights::StateDict(*m.detector).WithPrefixAdded("detector.");
    for (const auto& [k, t] : detector_state.items()) out.Set(k, t);
    const TensorMap vit_state = weights::StateDict(*m.vit).WithPrefixAdded("dinov2.");
    for (const auto& [k, t] : vit_state.items()) out.Set(k, t);
    meta["options"] = OptionsJson(o).dump();
    meta["config"] =
        nlohmann::json{{"descriptor", nets::DedodeDescriptorOptionsToJson(m.descriptor->options())},
                       {"dinov2", m.vit->config().ToJson()},
                       {"detector", nets::DedodeDetectorOptionsToJson(m.detector->options())}}
            .dump();
    if (!val_pairs.empty()) meta["before"] = MetricsJson(report.before).dump();
  };
  hooks.validate = [&](int64_t, bool final) {
    TeacherMetrics r = Evaluate(m, *data_ptr, val_pairs, o);
    if (final) {
      report.after = r;
    } else {
      SetTrainMode(m, o);
    }
    return LoopValidation{MetricsJson(r)};
  };
  const int w = o.width, h = o.height;
  hooks.step = [&](int64_t step) {
    TeacherData& data = *data_ptr;
    // Per-step randomness from (seed, step) only, so a resumed run draws the same samples.
    std::mt19937_64 rng(SplitMix64(o.seed * 0x9E3779B97F4A7C15ull + static_cast<uint64_t>(step)));
    std::vector<std::string> names;
    std::vector<std::pair<size_t, size_t>> batch_pairs;  // image indices in `names`
    const size_t e0 = static_cast<size_t>(step % per_epoch) * o.batch +
                      static_cast<size_t>(step / per_epoch) * pairs.size();
    const size_t e1 =
        std::min(e0 + o.batch, static_cast<size_t>(step / per_epoch + 1) * pairs.size());
    for (size_t i = e0; i < e1; ++i) {
      const TeacherPair& p = pairs[order[i]];
      const bool swap = o.swap_pairs && (rng() & 1);
      names.push_back(swap ? p.image_b : p.image_a);
      names.push_back(swap ? p.image_a : p.image_b);
      batch_pairs.emplace_back(names.size() - 2, names.size() - 1);
    }
    auto [x, tokens] = data.Batch(names);
    at::Tensor desc_loss, det_loss;
    int desc_terms = 0, det_terms = 0;
    at::Tensor dense, logits;
    if (o.train_descriptor) dense = Describe(m.descriptor, x, tokens, o.train_vgg);
    if (o.train_detector) logits = m.detector->forward(x);
    for (size_t k = 0; k < batch_pairs.size(); ++k) {
      const auto [ia, ib] = batch_pairs[k];
      const ViewData &a = data.At(names[ia]), &b = data.At(names[ib]);
      if (o.train_descriptor) {
        const PairSample s = SampleKeypoints(a, b, o, rng);
        if (s.matched >= 1) {
          const at::Tensor da = nets::SampleDescriptors(dense.narrow(0, ia, 1),
                                                        Normalised(s.kp_a, w, h).to(device))[0];
          const at::Tensor db = nets::SampleDescriptors(dense.narrow(0, ib, 1),
                                                        Normalised(s.kp_b, w, h).to(device))[0];
          const at::Tensor ids = torch::arange(s.matched, torch::kLong);
          const at::Tensor l = losses::DualSoftmaxCorrespondenceLoss(
              da, db, torch::stack({ids, ids}, 1), o.dual_softmax);
          desc_loss = desc_loss.defined() ? desc_loss + l : l;
          ++desc_terms;
        }
      }
      if (o.train_detector) {
        const auto [ta, tb] = DetectorTargets(a, b, o);
        if (!ta.empty()) {
          const at::Tensor l =
              0.5 * (losses::KeypointLikelihoodLoss(logits[ia], torch::tensor(ta, torch::kLong)) +
                     losses::KeypointLikelihoodLoss(logits[ib], torch::tensor(tb, torch::kLong)));
          det_loss = det_loss.defined() ? det_loss + l : l;
          ++det_terms;
        }
      }
    }
    at::Tensor loss;
    double dl = 0, kl = 0;
    if (desc_terms > 0) {
      desc_loss = desc_loss / desc_terms;
      dl = desc_loss.item<double>();
      loss = desc_loss;
    }
    if (det_terms > 0) {
      det_loss = det_loss / det_terms;
      kl = det_loss.item<double>();
      loss = loss.defined() ? loss + o.detector_weight * det_loss : o.detector_weight * det_loss;
    }
    LoopStep r;
    r.update = loss.defined();  // no loss term in this batch: no update
    if (loss.defined()) {
      RIM_CHECK(std::isfinite(loss.item<double>()))
          << "teacher: loss became non-finite at step " << step;
      loss.backward();
      report.final_loss = loss.item<double>();
    }
    report.final_descriptor_loss = dl;
    report.final_detector_loss = kl;
    char postfix[96];
    std::snprintf(postfix, sizeof(postfix), "desc=%.3f det=%.3f", dl, kl);
    r.postfix = postfix;
    r.entry = {{"loss", report.final_loss},
               {"descriptor_loss", dl},
               {"detector_loss", kl},
               {"pairs", batch_pairs.size()},
               {"seconds", loop.seconds()}};
    return r;
  };
  const int64_t start = loop.Resume();
  report.resumed_from = start;

  data_ptr = std::make_unique<TeacherData>(m, o);
  TeacherData& data = *data_ptr;
  std::vector<TeacherPair> all = pairs;
  all.insert(all.end(), val_pairs.begin(), val_pairs.end());
  data.Add(all);
  report.cache_seconds = data.cache_seconds();

  loop.OpenLog();

  if (!have_before && !val_pairs.empty()) {
    report.before = Evaluate(m, data, val_pairs, o);
    if (!loop.log().Has(start, "validation")) loop.LogValidation(start, MetricsJson(report.before));
  }

  SetTrainMode(m, o);
  loop.Run();
  report.steps = total;
  report.seconds_per_step =
      total > start ? loop.seconds() / static_cast<double>(total - start) : 0.0;
  if (!val_pairs.empty()) loop.FinalValidation();
  m.descriptor->eval();
  m.detector->eval();
  if (!o.out_dir.empty()) {
    const std::map<std::string, std::string> meta = {
        {"stage", "teacher"}, {"steps", std::to_string(total)}, {"options", OptionsJson(o).dump()}};
    report.descriptor_checkpoint = o.out_dir + "/descriptor.safetensors";
    report.detector_checkpoint = o.out_dir + "/detector.safetensors";
    SaveTeacherDescriptor(report.descriptor_checkpoint, m, meta);
    SaveTeacherDetector(report.detector_checkpoint, m, meta);
  }
  return report;
}

}  // namespace rim::train
