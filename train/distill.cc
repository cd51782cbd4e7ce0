#include "train/distill.h"

#include <spdlog/spdlog.h>
#include <torch/torch.h>

#include <opencv2/calib3d.hpp>

#include <chrono>
#include <cmath>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <numeric>
#include <optional>
#include <random>
#include <set>
#include <unordered_map>

#include "data/core/check.h"
#include "data/core/choices.h"
#include "data/core/progress.h"
#include "data/db/database.h"
#include "data/db/queries.h"
#include "data/geo/attitude.h"
#include "infer/core/device.h"
#include "infer/core/image.h"
#include "infer/match/matchers.h"
#include "infer/nets/dedode_config.h"
#include "infer/nets/dedode_files.h"
#include "infer/weights/load.h"
#include "infer/weights/safetensors.h"
#include "infer/weights/state_dict.h"
#include "train/common.h"
#include "train/distributed.h"
#include "train/loop.h"

namespace rim::train {
namespace fs = std::filesystem;
using weights::TensorMap;

namespace {

at::Tensor LoadImages(const std::vector<std::string>& images, int height, int width,
                      c10::Device device) {
  std::vector<at::Tensor> v;
  v.reserve(images.size());
  for (const auto& p : images) v.push_back(LoadNetworkImage(p, height, width));
  return torch::stack(v).to(device);
}

// Heading difference in degrees, in [0, 180].
double HeadingDiff(double a, double b) {
  double d = std::fmod(std::abs(a - b), 360.0);
  return d > 180 ? 360 - d : d;
}

double YawOf(const Rigid3d& ecef_from_cam, const EnuFrame& area) {
  const Eigen::Matrix3d r =
      area.ecef_from_enu_rotation().transpose() * ecef_from_cam.RotationMatrix();
  return YawPitchRollFromEnu(r).yaw_deg;
}

// The VGG streams: one pass for both models when their weights are identical.
bool SameVgg(nets::RimStudent& student, DistillTeacher& teacher) {
  if (student->options().vgg_depth != teacher.descriptor->options().vgg_depth) return false;
  const TensorMap a = weights::StateDict(*student->vgg());
  const TensorMap b = weights::StateDict(*teacher.descriptor->vgg());
  if (a.size() != b.size()) return false;
  for (const auto& [k, t] : a.items()) {
    const at::Tensor* o = b.Find(k);
    if (!o || o->sizes() != t.sizes() || !at::equal(o->to(t.device()), t)) return false;
  }
  return true;
}

// Gives the teacher's descriptor its DINOv2 and freezes both (eval mode, no gradients).
void AttachAndFreeze(DistillTeacher& t) {
  nets::AttachDinov2(t.descriptor, t.vit);
  t.descriptor->eval();
  t.vit->eval();
  for (auto& p : t.descriptor->parameters()) p.set_requires_grad(false);
  for (auto& p : t.vit->parameters()) p.set_requires_grad(false);
}

// Sets train mode on what trains (the decoder, adapter) and eval everywhere else.
void StudentTrainMode(nets::RimStudent& student, bool train) {
  student->train(train);
  student->vgg()->eval();
}

// Frozen models of one distillation run and how each step reaches their outputs.
struct Models {
  nets::VprModel& retriever;
  nets::RimStudent& student;
  DistillTeacher& teacher;
  c10::Device device;
  int height, width;
  bool share_vgg = false;
  TokenCache* student_cache = nullptr;  // null: recompute
  TokenCache* teacher_cache = nullptr;

  at::Tensor StudentTokens(const std::vector<std::string>& names, const at::Tensor& x) const {
    if (student_cache) return student_cache->Get(names).features;
    return retriever->backbone()->forward(x).features;
  }
  at::Tensor TeacherTokens(const std::vector<std::string>& names, const at::Tensor& x) const {
    if (teacher_cache) return teacher_cache->Get(names).features;
    return teacher.descriptor->PatchTokens(x);
  }
  // Teacher map (no grad) and the student's VGG maps for a batch.
  std::pair<at::Tensor, std::vector<at::Tensor>> TeacherAndStudentVgg(
      const std::vector<std::string>& names, const at::Tensor& x) const {
    torch::NoGradGuard ng;
    std::vector<at::Tensor> vt = teacher.descriptor->vgg()->forward(x);
    at::Tensor dt = teacher.descriptor->Decode(vt, TeacherTokens(names, x));
    std::vector<at::Tensor> vs = share_vgg ? vt : student->vgg()->forward(x);
    return {dt, vs};
  }
};

// Grid descriptors (B, N, C), L2-normalised, of dense maps, and the grid's pixel coordinates.
at::Tensor GridIndex(int64_t size, int stride, c10::Device device) {
  return torch::arange(stride / 2, size, stride,
                       torch::TensorOptions().dtype(torch::kLong).device(device));
}
at::Tensor SampleGrid(const at::Tensor& dense, int stride) {
  at::Tensor ys = GridIndex(dense.size(2), stride, dense.device());
  at::Tensor xs = GridIndex(dense.size(3), stride, dense.device());
  at::Tensor g = dense.index_select(2, ys).index_select(3, xs);  // (B, C, gh, gw)
  g = g.flatten(2).transpose(1, 2);                              // (B, N, C), row-major
  return g / g.norm(2, -1, true).clamp_min(1e-8);
}
std::vector<cv::Point2f> GridPixels(int height, int width, int stride) {
  std::vector<cv::Point2f> p;
  for (int y = stride / 2; y < height; y += stride) {
    for (int x = stride / 2; x < width; x += stride)
      p.emplace_back(float(x) + 0.5f, float(y) + 0.5f);
  }
  return p;
}

// MNN matches (i, j) of two descriptor sets (N, C).
std::vector<std::pair<int64_t, int64_t>> Mnn(const at::Tensor& a, const at::Tensor& b) {
  match::Matches m = match::MutualNearestNeighbours(a.unsqueeze(0), b.unsqueeze(0));
  std::vector<std::pair<int64_t, int64_t>> out;
  if (m.size() == 0) return out;
  at::Tensor idx = m.indices.to(torch::kCPU).contiguous();
  auto acc = idx.accessor<int64_t, 2>();
  for (int64_t k = 0; k < idx.size(0); ++k) out.emplace_back(acc[k][1], acc[k][2]);
  return out;
}

int64_t FundamentalInliers(const std::vector<std::pair<int64_t, int64_t>>& matches,
                           const std::vector<cv::Point2f>& grid, double px) {
  if (matches.size() < 8) return 0;
  std::vector<cv::Point2f> a, b;
  for (const auto& [i, j] : matches) {
    a.push_back(grid[size_t(i)]);
    b.push_back(grid[size_t(j)]);
  }
  cv::Mat mask;
  cv::Mat f = cv::findFundamentalMat(a, b, cv::USAC_MAGSAC, px, 0.999, 10000, mask);
  if (f.empty() || mask.empty()) return 0;
  return cv::countNonZero(mask);
}

// The validation set with the teacher's side computed once.
class Validator {
 public:
  Validator(const Models& m, const std::vector<DistillPair>& pairs, const DistillOptions& o)
      : m_(m), pairs_(pairs), o_(o), grid_(GridPixels(o.height, o.width, o.val_stride)) {
    for (const auto& p : pairs_) {
      for (const std::string* n : {&p.a, &p.b}) {
        if (!index_.count(*n)) {
          index_[*n] = images_.size();
          images_.push_back(*n);
        }
      }
    }
    teacher_grid_ = Encode(/*teacher=*/true);
    for (const auto& p : pairs_) {
      auto mt = Mnn(teacher_grid_[index_.at(p.a)], teacher_grid_[index_.at(p.b)]);
      teacher_inliers_.push_back(FundamentalInliers(mt, grid_, o_.val_ransac_px));
      teacher_matches_.push_back(std::set<std::pair<int64_t, int64_t>>(mt.begin(), mt.end()));
    }
  }

  DistillMetrics Run() {
    DistillMetrics r;
    r.pairs = int64_t(pairs_.size());
    if (pairs_.empty()) return r;
    std::vector<at::Tensor> sg = Encode(/*teacher=*/false);
    double cos_sum = 0;
    for (size_t i = 0; i < images_.size(); ++i)
      cos_sum += (sg[i] * teacher_grid_[i]).sum(-1).mean().item<double>();
    r.cosine = cos_sum / double(images_.size());
    std::map<std::string, std::pair<int64_t, int64_t>> by_kind;  // kind -> (agreed, teacher)
    int64_t agreed = 0, exact = 0, total = 0;
    double si = 0, ti = 0, sm = 0, tm = 0;
    for (size_t k = 0; k < pairs_.size(); ++k) {
      const auto& p = pairs_[k];
      auto ms = Mnn(sg[index_.at(p.a)], sg[index_.at(p.b)]);
      std::unordered_map<int64_t, int64_t> student_j;
      for (const auto& [i, j] : ms) student_j[i] = j;
      int64_t same = 0;
      for (const auto& [i, j] : teacher_matches_[k]) {
        auto it = student_j.find(i);
        if (it == student_j.end()) continue;
        exact += it->second == j ? 1 : 0;
        const cv::Point2f d = grid_[size_t(it->second)] - grid_[size_t(j)];
        same += std::max(std::abs(d.x), std::abs(d.y)) <= o_.val_agree_px + 1e-3 ? 1 : 0;
      }
      agreed += same;
      total += int64_t(teacher_matches_[k].size());
      by_kind[p.kind].first += same;
      by_kind[p.kind].second += int64_t(teacher_matches_[k].size());
      si += double(FundamentalInliers(ms, grid_, o_.val_ransac_px));
      ti += double(teacher_inliers_[k]);
      sm += double(ms.size());
      tm += double(teacher_matches_[k].size());
    }
    const double n = double(pairs_.size());
    r.agreement = total > 0 ? double(agreed) / double(total) : 0.0;
    r.exact_agreement = total > 0 ? double(exact) / double(total) : 0.0;
    for (const auto& [kind, c] : by_kind)
      r.agreement_by_kind[kind] = c.second > 0 ? double(c.first) / double(c.second) : 0.0;
    r.student_inliers = si / n;
    r.teacher_inliers = ti / n;
    r.student_matches = sm / n;
    r.teacher_matches = tm / n;
    return r;
  }

 private:
  std::vector<at::Tensor> Encode(bool teacher) {
    torch::NoGradGuard ng;
    const bool was_training = m_.student->is_training();
    StudentTrainMode(m_.student, false);
    std::vector<at::Tensor> out;
    for (size_t b0 = 0; b0 < images_.size(); b0 += size_t(o_.val_batch)) {
      std::vector<std::string> names(
          images_.begin() + long(b0),
          images_.begin() + long(std::min(images_.size(), b0 + size_t(o_.val_batch))));
      at::Tensor x = LoadImages(names, o_.height, o_.width, m_.device);
      at::Tensor dense;
      if (teacher) {
        dense = m_.teacher.descriptor->Decode(m_.teacher.descriptor->vgg()->forward(x),
                                              m_.TeacherTokens(names, x));
      } else {
        dense = m_.student->Decode(m_.student->vgg()->forward(x), m_.StudentTokens(names, x));
      }
      at::Tensor g = SampleGrid(dense, o_.val_stride).to(torch::kCPU);
      for (int64_t i = 0; i < g.size(0); ++i) out.push_back(g[i].contiguous());
    }
    StudentTrainMode(m_.student, was_training);
    return out;
  }

  const Models& m_;
  const std::vector<DistillPair>& pairs_;
  const DistillOptions& o_;
  std::vector<cv::Point2f> grid_;
  std::vector<std::string> images_;
  std::map<std::string, size_t> index_;
  std::vector<at::Tensor> teacher_grid_;
  std::vector<std::set<std::pair<int64_t, int64_t>>> teacher_matches_;
  std::vector<int64_t> teacher_inliers_;
};

nlohmann::json MetricsJson(const DistillMetrics& m) {
  return {{"cosine", m.cosine},
          {"agreement", m.agreement},
          {"exact_agreement", m.exact_agreement},
          {"agreement_by_kind", m.agreement_by_kind},
          {"student_inliers", m.student_inliers},
          {"teacher_inliers", m.teacher_inliers},
          {"student_matches", m.student_matches},
          {"teacher_matches", m.teacher_matches},
          {"pairs", m.pairs}};
}

double Select(const DistillMetrics& m, SelectMetric metric) {
  return metric == SelectMetric::kAgreement ? m.agreement : m.cosine;
}

// Relative error of float16 rounding and its effect on a decoded map.
double RelError(const at::Tensor& f32) {
  const at::Tensor back = f32.to(torch::kHalf).to(torch::kFloat);
  return ((back - f32).abs().max() / f32.abs().max().clamp_min(1e-30)).item<double>();
}
std::pair<double, double> MapCosine(const at::Tensor& a, const at::Tensor& b) {
  at::Tensor c = (losses::ChannelNormalize(a) * losses::ChannelNormalize(b)).sum(1);
  return {c.mean().item<double>(), c.min().item<double>()};
}

HalfCacheError MeasureHalfError(const Models& m, const std::vector<std::string>& images,
                                int batch) {
  torch::NoGradGuard ng;
  HalfCacheError e;
  std::vector<std::string> names(
      images.begin(), images.begin() + long(std::min<size_t>(images.size(), size_t(batch))));
  if (names.empty()) return e;
  const bool was_training = m.student->is_training();
  StudentTrainMode(m.student, false);
  at::Tensor x = LoadImages(names, m.height, m.width, m.device);
  std::vector<at::Tensor> vt = m.teacher.descriptor->vgg()->forward(x);
  std::vector<at::Tensor> vs = m.share_vgg ? vt : m.student->vgg()->forward(x);
  at::Tensor tt = m.teacher.descriptor->PatchTokens(x);
  at::Tensor ts = m.retriever->backbone()->forward(x).features;
  auto half = [](const at::Tensor& t) { return t.to(torch::kHalf).to(torch::kFloat); };
  e.teacher_token_rel = RelError(tt);
  e.student_token_rel = RelError(ts);
  std::tie(e.teacher_map_cos_mean, e.teacher_map_cos_min) =
      MapCosine(m.teacher.descriptor->Decode(vt, tt), m.teacher.descriptor->Decode(vt, half(tt)));
  std::tie(e.student_map_cos_mean, e.student_map_cos_min) =
      MapCosine(m.student->Decode(vs, ts), m.student->Decode(vs, half(ts)));
  e.images = int64_t(names.size());
  StudentTrainMode(m.student, was_training);
  return e;
}

nlohmann::json OptionsJson(const DistillOptions& o) {
  return {{"lr", o.lr},
          {"weight_decay", o.weight_decay},
          {"batch", o.batch},
          {"epochs", o.epochs},
          {"accumulate", o.accumulate},
          {"seed", o.seed},
          {"height", o.height},
          {"width", o.width},
          {"linear_schedule", o.linear_schedule},
          {"end_factor", o.end_factor},
          {"lambda_mse", o.loss.lambda_mse},
          {"lambda_cos", o.loss.lambda_cos},
          {"lambda_sgn", o.loss.lambda_sgn},
          {"hard_fraction", o.loss.hard_fraction},
          {"hard_weight", o.loss.hard_weight},
          {"cache_tokens", o.cache_tokens},
          {"cache_half", o.cache_half},
          {"val_stride", o.val_stride},
          {"val_agree_px", o.val_agree_px},
          {"val_ransac_px", o.val_ransac_px},
          {"select_metric", SelectMetricName(o.select_metric)}};
}

}  // namespace

// ---------------------------------------------------------------------------------------------
const std::vector<std::pair<std::string, SelectMetric>>& SelectMetricChoices() {
  static const std::vector<std::pair<std::string, SelectMetric>> choices = {
      {"cosine", SelectMetric::kCosine}, {"agreement", SelectMetric::kAgreement}};
  return choices;
}

std::string SelectMetricName(SelectMetric metric) {
  return ChoiceName(SelectMetricChoices(), metric, "select_metric");
}

void DistillOptions::Check() const {
  TrainOptions::Check();
  RIM_CHECK(precision == Precision::kFloat32)
      << "distillation trains in fp32 only (got precision " << PrecisionName(precision) << ")";
  loss.Check();
  RIM_CHECK(loss.lambda_mse > 0 || loss.lambda_cos > 0 || loss.lambda_sgn > 0)
      << "the distillation loss weights lambda_mse, lambda_cos and lambda_sgn are all 0: the "
         "student would train on a loss of 0";
  RIM_CHECK_GT(val_batch, 0) << "val_batch must be positive";
  RIM_CHECK(val_stride > 0 && val_stride <= std::min(height, width))
      << "val_stride must be in [1, " << std::min(height, width) << "], got " << val_stride;
  RIM_CHECK_GE(val_agree_px, 0) << "val_agree_px must be >= 0";
  RIM_CHECK_GT(val_ransac_px, 0) << "val_ransac_px must be positive";
  SelectMetricName(select_metric);
}

std::vector<std::string> DistillTrainingImages(const std::vector<std::string>& db_dirs,
                                               const std::vector<std::string>& queries_csvs) {
  std::vector<std::string> out;
  std::set<std::string> seen;
  auto add = [&](const std::string& p) {
    if (seen.insert(p).second) out.push_back(p);
  };
  for (const auto& dir : db_dirs) {
    ReferenceDb db = ReferenceDb::Open(dir);
    for (const ViewRow& v : db.views()) add(db.Path(v.image));
  }
  for (const auto& csv : queries_csvs) {
    const std::string qdir = fs::path(csv).parent_path().string();
    for (const QueryRow& q : ReadQueriesCsv(csv)) add((fs::path(qdir) / q.image).string());
  }
  RIM_CHECK(!out.empty())
      << "distillation: no training images in the given databases and query sets";
  return out;
}

std::vector<DistillPair> MakeValidationPairs(const std::string& queries_csv,
                                             const std::string& db_dir, int neighbours,
                                             int ref_pairs) {
  RIM_CHECK(neighbours >= 0 && ref_pairs >= 0) << "validation pair counts must be >= 0";
  ReferenceDb db = ReferenceDb::Open(db_dir);
  const auto& views = db.views();
  RIM_CHECK_GE(views.size(), 2) << db_dir << ": validation needs at least 2 reference views";
  std::vector<double> yaw;
  for (const auto& v : views) yaw.push_back(YawOf(v.ecef_from_cam, db.area()));
  // Views within 45 degrees of `heading`, nearest first, excluding `skip` and those closer than
  // `min_dist` metres.
  auto nearest = [&](const Eigen::Vector3d& c, double heading, int64_t skip, double min_dist) {
    std::vector<std::pair<double, size_t>> cand;
    for (size_t i = 0; i < views.size(); ++i) {
      if (int64_t(i) == skip || HeadingDiff(yaw[i], heading) > 45.0) continue;
      const double d = (views[i].ecef_from_cam.translation - c).norm();
      if (d > min_dist) cand.emplace_back(d, i);
    }
    std::sort(cand.begin(), cand.end());
    return cand;
  };
  std::vector<DistillPair> pairs;
  if (!queries_csv.empty() && neighbours > 0) {
    const std::string qdir = fs::path(queries_csv).parent_path().string();
    for (const QueryRow& q : ReadQueriesCsv(queries_csv)) {
      if (!q.ecef_from_cam) continue;
      auto cand =
          nearest(q.ecef_from_cam->translation, YawOf(*q.ecef_from_cam, db.area()), -1, -1.0);
      for (size_t k = 0; k < cand.size() && k < size_t(neighbours); ++k) {
        pairs.push_back(
            {(fs::path(qdir) / q.image).string(), db.Path(views[cand[k].second].image), "uav-ref"});
      }
    }
  }
  const size_t n = std::min(views.size(), size_t(ref_pairs));
  for (size_t k = 0; k < n; ++k) {
    const size_t i = k * views.size() / n;
    auto cand = nearest(views[i].ecef_from_cam.translation, yaw[i], int64_t(i), 0.01);
    if (cand.empty()) continue;
    pairs.push_back(
        {db.Path(views[i].image), db.Path(views[cand.front().second].image), "ref-ref"});
  }
  RIM_CHECK(!pairs.empty()) << "no validation pair could be formed from " << queries_csv << " and "
                            << db_dir;
  return pairs;
}

DistillTeacher MakeDistillTeacher(const std::string& preset, uint64_t seed,
                                  int64_t descriptor_dim) {
  torch::manual_seed(seed);
  DistillTeacher t;
  nets::DinoV2Config vit;
  nets::DedodeDescriptorOptions o;
  if (preset == "tiny") {
    vit = nets::DinoV2Config::Tiny();
    o = nets::TinyDedodeDescriptorGOptions(vit.embed_dim, descriptor_dim);
  } else if (preset == "paper") {
    vit = nets::DinoV2Config::ViTL14();
    RIM_CHECK_EQ(descriptor_dim, 256)
        << "the paper teacher (DeDoDe-G) has 256-d descriptors, asked for " << descriptor_dim;
    o = nets::DedodeDescriptorGOptions(vit.embed_dim);
  } else {
    RIM_FAIL() << "unknown teacher preset '" << preset << "' (expected tiny or paper)";
  }
  t.vit = nets::DinoVisionTransformer(vit);
  nets::InitDinoV2Weights(t.vit);
  t.descriptor = nets::DedodeDescriptor(o);
  AttachAndFreeze(t);
  return t;
}

DistillTeacher LoadDistillTeacher(const std::string& descriptor_path,
                                  const std::string& dinov2_path) {
  nets::DescriptorWithVit d = nets::LoadDedodeDescriptorFile(descriptor_path, dinov2_path);
  RIM_CHECK(d.descriptor->options().with_dinov2)
      << descriptor_path << ": the teacher must be a DeDoDe-G descriptor (with DINOv2)";
  RIM_CHECK(d.vit) << descriptor_path
                   << " holds no DINOv2; give its weights (dinov2_vitl14_pretrain.pth)";
  DistillTeacher t;
  t.descriptor = d.descriptor;
  t.vit = d.vit;
  AttachAndFreeze(t);
  return t;
}

nets::RimStudent MakeDistillStudent(const std::string& preset, const nets::VprModel& retriever,
                                    const DistillTeacher& teacher, uint64_t seed) {
  torch::manual_seed(seed);
  const int64_t width = retriever->config().backbone.model.embed_dim;
  const int64_t d = teacher.descriptor->options().descriptor_dim;
  nets::RimStudentOptions o;
  if (preset == "tiny") {
    o = nets::TinyRimStudentOptions(width, d);
  } else if (preset == "paper") {
    o.token_dim = width;
    o.descriptor_dim = d;
    o.vgg_depth = teacher.descriptor->options().vgg_depth;
    o.stages = nets::RimStudentNativeStages(width);
    // G's layout: each stage emits 256 descriptor channels plus its context.
    for (auto& s : o.stages) s.refiner.out_dim += d - 256;
  } else {
    RIM_FAIL() << "unknown student preset '" << preset << "' (expected tiny or paper)";
  }
  nets::RimStudent s(o);
  if (o.vgg_depth == teacher.descriptor->options().vgg_depth) {
    weights::LoadStateDict(*s->vgg(), weights::StateDict(*teacher.descriptor->vgg()));
  }
  s->eval();
  return s;
}

std::vector<std::pair<std::string, at::Tensor>> StudentTrainableParameters(
    nets::RimStudent& student) {
  std::vector<std::pair<std::string, at::Tensor>> out;
  for (auto& p : student->named_parameters()) {
    if (!StartsWith(p.key(), "encoder.")) out.emplace_back(p.key(), p.value());
  }
  return out;
}

DistillMetrics ValidateDistill(nets::VprModel& retriever, nets::RimStudent& student,
                               DistillTeacher& teacher, const std::vector<DistillPair>& pairs,
                               const DistillOptions& o) {
  o.Check();
  Models m{retriever, student, teacher, o.device, o.height, o.width};
  Validator v(m, pairs, o);
  return v.Run();
}

DistillReport TrainDistill(nets::VprModel& retriever, nets::RimStudent& student,
                           DistillTeacher& teacher, const std::vector<std::string>& train_images,
                           const std::vector<DistillPair>& val_pairs, const DistillOptions& o,
                           const GradientReducer& reduce) {
  o.Check();
  RIM_CHECK(!train_images.empty()) << "distillation needs training images";
  RIM_CHECK(teacher.descriptor && teacher.descriptor->has_dinov2())
      << "distillation needs a DeDoDe-G teacher with its DINOv2";
  RIM_CHECK_EQ(student->options().descriptor_dim, teacher.descriptor->options().descriptor_dim)
      << "student emits " << student->options().descriptor_dim << " channels, the teacher "
      << teacher.descriptor->options().descriptor_dim;
  RIM_CHECK_EQ(student->options().token_dim, retriever->config().backbone.model.embed_dim)
      << "student expects " << student->options().token_dim << "-d tokens, the retriever gives "
      << retriever->config().backbone.model.embed_dim;
  const c10::Device device = o.device;
  retriever->to(device);
  student->to(device);
  teacher.descriptor->to(device);
  teacher.vit->to(device);
  // Everything frozen but the decoder (and adapter).
  retriever->eval();
  teacher.descriptor->eval();
  teacher.vit->eval();
  for (auto& p : retriever->parameters()) p.set_requires_grad(false);
  for (auto& p : teacher.descriptor->parameters()) p.set_requires_grad(false);
  for (auto& p : teacher.vit->parameters()) p.set_requires_grad(false);
  for (auto& p : student->vgg()->parameters()) p.set_requires_grad(false);
  const auto named = StudentTrainableParameters(student);
  std::vector<at::Tensor> params;
  int64_t trainable = 0;
  for (const auto& [k, p] : named) {
    p.set_requires_grad(true);
    params.push_back(p);
    trainable += p.numel();
  }
  RIM_CHECK(!params.empty()) << "distillation: the student has no decoder parameters";

  DataParallel single;
  DataParallel& dp = o.parallel ? *o.parallel : single;
  const bool main_rank = dp.is_main();
  if (dp.active()) {
    std::vector<at::Tensor> state;
    for (auto& p : student->parameters()) state.push_back(p);
    for (auto& b : student->buffers()) state.push_back(b);
    dp.Broadcast(state);
  }
  Models m{retriever, student, teacher, device, o.height, o.width};
  m.share_vgg = SameVgg(student, teacher);
  spdlog::info(
      "distill: {} trainable decoder parameters, {} images, {} validation pairs, VGG pass {}",
      trainable, train_images.size(), val_pairs.size(), m.share_vgg ? "shared" : "separate");

  // Token caches: both frozen ViTs once per image (validation images too).
  DistillReport report;
  std::unique_ptr<TokenCache> student_cache, teacher_cache;
  if (o.cache_tokens) {
    std::vector<std::string> all = train_images;
    for (const auto& p : val_pairs) all.insert(all.end(), {p.a, p.b});
    if (o.cache_half) report.half_error = MeasureHalfError(m, train_images, o.batch);
    student_cache = std::make_unique<TokenCache>(retriever->backbone(), o.height, o.width, device,
                                                 o.cache_half);
    auto desc = teacher.descriptor;
    teacher_cache = std::make_unique<TokenCache>(
        [desc](const at::Tensor& x) {
          nets::BackboneOutput out;
          out.features = desc->PatchTokens(x);
          return out;
        },
        o.height, o.width, device, o.cache_half);
    student_cache->Add(all, o.val_batch, o.progress);
    teacher_cache->Add(all, o.val_batch, o.progress);
    report.cache_seconds = student_cache->seconds_encoding() + teacher_cache->seconds_encoding();
    m.student_cache = student_cache.get();
    m.teacher_cache = teacher_cache.get();
  }

  // Seeded batch order of every epoch (the last partial batch of an epoch is kept).
  std::mt19937_64 rng(o.seed);
  std::vector<std::vector<std::string>> batches;
  std::vector<int64_t> epoch_end;  // micro-batch index after each epoch
  for (int e = 0; e < o.epochs; ++e) {
    std::vector<size_t> order(train_images.size());
    std::iota(order.begin(), order.end(), 0);
    std::shuffle(order.begin(), order.end(), rng);
    for (size_t b = 0; b < order.size(); b += size_t(o.batch)) {
      std::vector<std::string> names;
      for (size_t i = b; i < std::min(order.size(), b + size_t(o.batch)); ++i)
        names.push_back(train_images[order[i]]);
      batches.push_back(std::move(names));
    }
    epoch_end.push_back(int64_t(batches.size()));
  }
  const int64_t micro_total = int64_t(batches.size());
  const int64_t steps_all = (micro_total + o.accumulate - 1) / o.accumulate;
  const int64_t total_steps =
      o.max_steps > 0 ? std::min<int64_t>(o.max_steps, steps_all) : steps_all;
  // Steps after which validation runs.
  std::set<int64_t> validate_at;
  if (o.validate_every > 0) {
    for (int64_t s = o.validate_every; s <= steps_all; s += o.validate_every) validate_at.insert(s);
  } else {
    for (int64_t e : epoch_end) validate_at.insert((e + o.accumulate - 1) / o.accumulate);
  }
  // A run cut short by max_steps stops like a killed one: its last validation (for the report)
  // does not compete for the best checkpoint, so a resumed run ends as an uninterrupted one.
  validate_at.insert(steps_all);
  validate_at.erase(validate_at.upper_bound(total_steps), validate_at.end());

  torch::optim::AdamW opt(params, torch::optim::AdamWOptions(o.lr).weight_decay(o.weight_decay));
  const std::string best_path = o.out_dir.empty() ? "" : o.out_dir + "/student.safetensors";
  const std::string options_json = OptionsJson(o).dump();
  LoopOptions lo = LoopOptionsFrom(o, "distill", total_steps);
  lo.writer = main_rank;
  // Linear decay to lr * end_factor over the whole schedule (max_steps cuts it like a kill, so a
  // resumed run keeps the learning rates of an uninterrupted one).
  lo.schedule_steps = steps_all;
  if (!val_pairs.empty()) lo.validate_at = validate_at;
  lo.validation_in_step_entry = false;
  lo.select_best = true;
  lo.wrong_stage = [](const std::string& path, const std::string& found) {
    return path + ": not a distillation checkpoint (stage '" + found + "')";
  };
  Loop loop(lo, opt, named);
  std::unique_ptr<Validator> validator;
  LoopHooks& hooks = loop.hooks;
  hooks.load_state = [&](const weights::SafetensorsFile& ck) {
    LoadPrefixed(*student, ck.tensors, "student.");
  };
  hooks.save_state = [&](TensorMap& out, std::map<std::string, std::string>& meta) {
    out = weights::StateDict(*student).WithPrefixAdded("student.");
    meta["options"] = options_json;
    meta["config"] = nets::RimStudentOptionsToJson(student->options()).dump();
  };
  hooks.validate = [&](int64_t, bool final) {
    DistillMetrics r = validator->Run();
    report.final_metrics = r;
    if (!final) StudentTrainMode(student, true);
    return LoopValidation{MetricsJson(r), Select(r, o.select_metric)};
  };
  hooks.on_best = [&](int64_t done) {
    if (!best_path.empty() && main_rank) {
      nets::SaveRimStudent(best_path, student,
                           {{"stage", "distill"},
                            {"step", std::to_string(done)},
                            {"metrics", loop.best().metrics.dump()},
                            {"options", options_json}});
    }
  };
  int64_t images = 0;
  double last_loss = 0;
  hooks.step = [&](int64_t step) {
    double loss_sum = 0, mse = 0, cs = 0, sg = 0;
    int micro = 0;
    for (int64_t mb = step * o.accumulate;
         mb < std::min<int64_t>((step + 1) * o.accumulate, micro_total); ++mb) {
      // This rank's share of the batch; the loss is scaled so that the ranks' gradients sum to
      // the gradient of the whole batch's mean (the decoder's BatchNorm sees the local share).
      const auto& batch_names = batches[size_t(mb)];
      const auto [b0, b1] = dp.Share(int64_t(batch_names.size()));
      const std::vector<std::string> names(batch_names.begin() + b0, batch_names.begin() + b1);
      const double share = double(names.size()) / double(batch_names.size());
      double l = 0, t_mse = 0, t_cos = 0, t_sgn = 0;
      if (!names.empty()) {
        at::Tensor x = LoadImages(names, o.height, o.width, device);
        auto [dt, vs] = m.TeacherAndStudentVgg(names, x);
        at::Tensor tokens;
        {
          torch::NoGradGuard ng;
          tokens = m.StudentTokens(names, x);
        }
        at::Tensor ds = student->Decode(vs, tokens);
        losses::LocalDistillTerms terms = losses::LocalDistillationTerms(ds, dt, o.loss);
        l = terms.loss.item<double>() * share;
        RIM_CHECK(std::isfinite(l)) << "distill: loss became non-finite at step " << step;
        (terms.loss * (share / o.accumulate)).backward();
        t_mse = terms.mse.mean().item<double>() * share;
        t_cos = terms.cos.mean().item<double>() * share;
        t_sgn = terms.sgn.mean().item<double>() * share;
      }
      if (dp.active()) {
        l = dp.AllReduceSum(l), t_mse = dp.AllReduceSum(t_mse);
        t_cos = dp.AllReduceSum(t_cos), t_sgn = dp.AllReduceSum(t_sgn);
      }
      loss_sum += l;
      mse += t_mse;
      cs += t_cos;
      sg += t_sgn;
      images += int64_t(batch_names.size());
      ++micro;
    }
    if (reduce) {
      reduce(params);
    } else {
      dp.AllReduceGradients(params);  // identity in a single process
    }
    const double k = std::max(1, micro);
    last_loss = loss_sum / k;
    LoopStep r;
    char postfix[64];
    std::snprintf(postfix, sizeof(postfix), "loss=%.4f", last_loss);
    r.postfix = postfix;
    const double lr =
        static_cast<torch::optim::AdamWOptions&>(opt.param_groups().front().options()).lr();
    r.entry = {
        {"loss", last_loss}, {"mse", mse / k},
        {"cos", cs / k},     {"sgn", sg / k},
        {"lr", lr},          {"images_per_s", double(images) / std::max(1e-9, loop.seconds())}};
    return r;
  };

  const int64_t start_step = loop.Begin();
  report.resumed_from = start_step;
  if (!val_pairs.empty()) {
    validator = std::make_unique<Validator>(m, val_pairs, o);
    report.initial = validator->Run();
    if (!loop.log().Has(start_step, "validation"))  // a resume after a validation at that step
      loop.LogValidation(start_step, MetricsJson(report.initial));
    spdlog::info(
        "distill: validation at step {}: cosine {:.4f}, agreement {:.4f}, inliers {:.1f} (teacher "
        "{:.1f})",
        start_step, report.initial.cosine, report.initial.agreement, report.initial.student_inliers,
        report.initial.teacher_inliers);
  }

  StudentTrainMode(student, true);
  loop.Run();
  StudentTrainMode(student, false);
  report.steps = total_steps;
  report.final_loss = last_loss;
  report.images_per_second = double(images) / std::max(1e-9, loop.seconds());
  if (validator) loop.FinalValidation();
  const nlohmann::json& best_json = loop.best().metrics;
  report.best_step = loop.best().step;
  report.best_validated = !best_json.is_null();
  if (!report.best_validated) {  // student.safetensors becomes the last step's (below)
    report.best = report.final_metrics;
    report.best_step = total_steps;
  } else {
    report.best.cosine = best_json.value("cosine", 0.0);
    report.best.agreement = best_json.value("agreement", 0.0);
    report.best.exact_agreement = best_json.value("exact_agreement", 0.0);
    report.best.student_inliers = best_json.value("student_inliers", 0.0);
    report.best.teacher_inliers = best_json.value("teacher_inliers", 0.0);
    report.best.pairs = best_json.value("pairs", int64_t(0));
  }
  if (!o.out_dir.empty() && main_rank) {
    report.last_checkpoint = o.out_dir + "/student_last.safetensors";
    nets::SaveRimStudent(
        report.last_checkpoint, student,
        {{"stage", "distill"}, {"step", std::to_string(total_steps)}, {"options", options_json}});
    if (fs::exists(best_path)) {
      report.best_checkpoint = best_path;
    } else {
      fs::copy_file(report.last_checkpoint, best_path, fs::copy_options::overwrite_existing);
      report.best_checkpoint = best_path;
    }
  }
  dp.Barrier();  // the other ranks return once the students are on disk
  return report;
}

}  // namespace rim::train
