// The coordinate conventions between the stages of the RIM path, pinned by scenes with a known
// answer (issue: detector output -> descriptor sampling -> matching -> PnP):
//   - descriptor sampling reads the cell whose centre a keypoint names (normalised x = (2 i + 1) /
//   W - 1);
//   - keypoints leave the backend in the camera convention of the ORIGINAL image (centre at i +
//   0.5),
//     whatever size the network ran at;
//   - PnP lifts them through the reference coordinate map at the same convention.
// The planted two-view scene: the query is the reference view itself, rendered at another
// resolution with the camera scaled to match. The network sees (almost) the same input for both,
// so every stage must agree to a small fraction of a pixel and PnP must return the reference pose.
// Measured: the path as it is recovers the pose within 6 mm and 0.002 degrees, with a median
// reprojection error of 0.002 px. A half-pixel slip (the backend's keypoints converted with the
// OpenCV convention instead of the camera one, tried once) gives 0.12-0.18 m, 0.024-0.038 degrees
// and 0.02-0.04 px: each bound below sits between the two.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <Eigen/Core>
#include <filesystem>

#include "data/dbbuild/build.h"
#include "data/db/database.h"
#include "data/db/queries.h"
#include "data/geo/rigid3.h"
#include "data/mesh/world.h"
#include "data/render/renderer.h"
#include "data/render/sampler.h"
#include "infer/localize/build_index.h"
#include "infer/localize/features.h"
#include "infer/localize/localizer.h"
#include "infer/nets/dedode.h"
#include "infer/nets/keypoints.h"
#include "infer/nets/rim_model.h"
#include "tests/test_util.h"

namespace rim::localize {
namespace {
namespace fs = std::filesystem;

// A dense map whose channels hold each cell's own column and row: sampling at the normalised
// centre of cell (i, j) must return exactly (i, j), and half way between two centres their mean.
TEST(Conventions, DescriptorSamplingReadsTheCellAKeypointNames) {
  const int64_t w = 7, h = 5;
  at::Tensor cols = torch::arange(w, torch::kFloat).view({1, w}).expand({h, w});
  at::Tensor rows = torch::arange(h, torch::kFloat).view({h, 1}).expand({h, w});
  at::Tensor dense = torch::stack({cols, rows}).unsqueeze(0);  // (1, 2, H, W)
  std::vector<float> centres;
  for (int j = 0; j < h; ++j) {
    for (int i = 0; i < w; ++i) {
      centres.push_back(float(i) + 0.5f);
      centres.push_back(float(j) + 0.5f);
    }
  }
  at::Tensor px = torch::tensor(centres).view({1, -1, 2});
  at::Tensor kp = nets::PixelToNormalized(px, w, h, nets::PixelConvention::kCamera);
  // The normalised centre of cell i is (2 i + 1) / W - 1 (DeDoDe's convention).
  EXPECT_NEAR(kp[0][1][0].item<float>(), 3.0f / 7.0f - 1.0f, 1e-6f);
  at::Tensor s = nets::SampleDescriptors(dense, kp);  // (1, N, 2)
  for (int j = 0; j < h; ++j) {
    for (int i = 0; i < w; ++i) {
      const int n = j * int(w) + i;
      EXPECT_NEAR(s[0][n][0].item<float>(), float(i), 1e-5f) << "cell " << i << "," << j;
      EXPECT_NEAR(s[0][n][1].item<float>(), float(j), 1e-5f) << "cell " << i << "," << j;
    }
  }
  // Between the centres of cells (2, 1) and (3, 2): bilinear, the mean of both coordinates.
  at::Tensor mid = nets::PixelToNormalized(torch::tensor({3.0f, 2.0f}).view({1, 1, 2}), w, h,
                                           nets::PixelConvention::kCamera);
  at::Tensor m = nets::SampleDescriptors(dense, mid);
  EXPECT_NEAR(m[0][0][0].item<float>(), 2.5f, 1e-5f);
  EXPECT_NEAR(m[0][0][1].item<float>(), 1.5f, 1e-5f);
  // The backend's conversion to image pixels is the inverse at any image size (a resize keeps the
  // normalised frame): the same keypoint is at twice the pixel coordinates in a twice-as-large
  // image.
  at::Tensor u1 = NormalizedToPixels(kp[0], int(w), int(h));
  at::Tensor u2 = NormalizedToPixels(kp[0], int(2 * w), int(2 * h));
  EXPECT_LT((u1 - px[0]).abs().max().item<float>(), 1e-5f);
  EXPECT_LT((u2 - 2 * px[0]).abs().max().item<float>(), 1e-5f);
}

struct PlantedScene {
  std::string db_dir, query_dir;
  std::vector<QueryRow> queries;
};

// Four oblique reference views (224 x 168) over a synthetic town; the queries are view 0 rendered
// at 2x and 1.5x its resolution with the camera scaled to match, so their answer is view 0's pose.
PlantedScene& Scene() {
  static PlantedScene* scene = [] {
    auto* s = new PlantedScene;
    WorldOptions wo = WorldPreset("urban");
    wo.size_m = 240;
    wo.texel_m = 0.5;
    const Mesh mesh = MakeSyntheticWorld(wo);
    const Renderer renderer(mesh, 2);
    const std::string root = test::MakeTempDir("conventions");
    s->db_dir = root + "/db";
    s->query_dir = root + "/queries";
    GridOptions g;
    g.x_min = g.y_min = -20;
    g.x_max = g.y_max = 20;
    g.spacing_m = 40;
    g.altitudes_m = {560};
    g.pitches_deg = {-80};
    g.yaws_deg = {30};
    BuildOptions b;
    b.camera = PinholeCamera::FromHorizontalFov(224, 168, 60.0);
    b.image_format = "png";
    b.progress = false;
    const std::vector<ViewSpec> views = GridViews(mesh.area, g);
    BuildDatabase(renderer, views, s->db_dir, b);
    fs::create_directories(s->query_dir + "/images");
    const Rigid3d pose = views[0].ecef_from_cam;
    const std::pair<int, int> sizes[] = {{448, 336}, {336, 252}};
    for (const auto& [qw, qh] : sizes) {
      const PinholeCamera qcam = b.camera.Scaled(qw, qh);
      const RenderedView v = renderer.Render(qcam, pose);
      cv::Mat rgb(v.height, v.width, CV_8UC3, const_cast<uint8_t*>(v.rgb.data())), bgr;
      cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
      const std::string id = "q" + std::to_string(qw);
      const std::string name = "images/" + id + ".png";
      cv::imwrite(s->query_dir + "/" + name, bgr);
      s->queries.push_back({id, name, qcam, pose});
    }
    return s;
  }();
  return *scene;
}

// Indexes the scene's database with the backend `o` and localizes every query (Top-4) at tight
// thresholds: a correct match is the same network cell in both views (reprojection well under a
// pixel); a neighbouring cell (1.5 px or more away) must not steer the pose.
std::vector<QueryResult> LocalizeScene(PlantedScene& s, const ReferenceDb& db,
                                       const BackendOptions& o) {
  auto backend = MakeBackend(o);
  IndexOptions io;
  io.out = test::MakeTempDir("conventions-index") + "/index";
  io.progress = false;
  BuildIndex(db, *backend, io);
  const retrieval::DatabaseIndex index =
      retrieval::DatabaseIndex::Open(io.out, backend->Identity());
  LocalizeOptions lo;
  lo.top_k = 4;
  lo.fundamental.threshold_px = 1.0;
  lo.pnp.reprojection_px = 1.0;
  Localizer loc(*backend, db, index, lo);
  std::vector<QueryResult> results;
  for (const QueryRow& q : s.queries)
    results.push_back(loc.Localize(q.id, s.query_dir + "/" + q.image, q.camera));
  return results;
}

TEST(Conventions, PlantedTwoViewSceneGivesTheReferencePoseThroughTheRimPath) {
  PlantedScene& s = Scene();
  const ReferenceDb db = ReferenceDb::Open(s.db_dir);
  ASSERT_EQ(db.views().size(), 4u);
  // The shipped foundation retriever and detector (keypoints on image structure, spread over the
  // view) with a random student: the two views are the same scene, so even random descriptors
  // match it, and the answer must come from the geometry alone.
  const std::string foundation = test::SourceDir() + "/weights/foundation";
  nets::RimModelSources parts;
  parts.retriever = foundation + "/retriever.safetensors";
  parts.detector = foundation + "/teacher_detector.safetensors";
  parts.preset = "tiny";
  const std::string model = test::MakeTempDir("conventions-model") + "/rim.safetensors";
  nets::SaveRimModel(nets::BuildRimModel(parts), model);
  BackendOptions o;
  o.kind = localize::LocalMethod::kRim;
  o.rim_model = model;
  o.height = o.width = 112;
  o.num_keypoints = 512;
  o.dual_softmax.threshold =
      0;            // mutual nearest neighbours: random descriptors give flat softmaxes
  o.refine_px = 0;  // random descriptors would move the points (refinement: the tests below)
  const std::vector<QueryResult> results = LocalizeScene(s, db, o);
  const std::string view0 = db.views()[0].id;
  for (size_t i = 0; i < s.queries.size(); ++i) {
    const QueryRow& q = s.queries[i];
    const QueryResult& r = results[i];
    ASSERT_TRUE(r.ok) << q.id << ": " << r.reason;
    ASSERT_FALSE(r.reranked.empty());
    EXPECT_EQ(r.reranked[0].id, view0) << q.id << ": verified on another view";
    EXPECT_GE(r.pnp_inliers, 200) << q.id;
    const Rigid3d& truth = *q.ecef_from_cam;
    const double centre_m = (r.ecef_from_cam.translation - truth.translation).norm();
    const double rot_deg = RotationAngle(r.ecef_from_cam.rotation, truth.rotation) * 180 / M_PI;
    EXPECT_LT(centre_m, 0.03) << q.id;
    EXPECT_LT(rot_deg, 0.008) << q.id;
    EXPECT_LT(r.reprojection_median_px, 0.01) << q.id;
  }
}

// The same scene through the separate backend with the shipped foundation teacher (trained
// descriptors) and featuremetric refinement on: the query is the reference view, so the refined
// points must stay on the same 3D points. Measured: 0.08-0.10 m, 0.02-0.03 degrees, median
// reprojection 0.21-0.28 px (the similarity peak is flat at the sub-pixel level, so refined
// points jitter by a fraction of a pixel; without refinement the scene gives 6 mm). A map read
// at the wrong scale or a whole-pixel shift moves points by pixels; the half-pixel convention of
// the map itself is pinned by RefinementMovesAMatchedQueryPointToTheReferenceDescriptor.
TEST(Conventions, PlantedTwoViewSceneKeepsThePoseWithRefinement) {
  PlantedScene& s = Scene();
  const ReferenceDb db = ReferenceDb::Open(s.db_dir);
  const std::string foundation = test::SourceDir() + "/weights/foundation";
  BackendOptions o;
  o.kind = localize::LocalMethod::kSeparate;
  o.retriever = foundation + "/retriever.safetensors";
  o.detector = foundation + "/teacher_detector.safetensors";
  o.descriptor = foundation + "/teacher_descriptor.safetensors";
  o.height = o.width = 112;
  o.num_keypoints = 512;
  o.refine_px = 2;
  const std::vector<QueryResult> results = LocalizeScene(s, db, o);
  for (size_t i = 0; i < s.queries.size(); ++i) {
    const QueryRow& q = s.queries[i];
    const QueryResult& r = results[i];
    ASSERT_TRUE(r.ok) << q.id << ": " << r.reason;
    const Rigid3d& truth = *q.ecef_from_cam;
    const double centre_m = (r.ecef_from_cam.translation - truth.translation).norm();
    const double rot_deg = RotationAngle(r.ecef_from_cam.rotation, truth.rotation) * 180 / M_PI;
    EXPECT_GE(r.pnp_inliers, 300) << q.id;
    EXPECT_LT(centre_m, 0.2) << q.id;
    EXPECT_LT(rot_deg, 0.06) << q.id;
    EXPECT_LT(r.reprojection_median_px, 0.45) << q.id;
  }
}

// Featuremetric refinement reads the dense map at the same convention: on a smooth planted map, a
// query keypoint placed off the point whose descriptor the reference holds moves back to it.
// Image 64 x 48, network map 32 x 24 (2 image pixels per map pixel); the planted point is off the
// map's cell centres and the search grid.
struct PlantedMap {
  ImageFeatures query;
  at::Tensor reference;  // (1, C): the dense map sampled at `target`
  Eigen::Vector2d target{30.7, 21.3};
};

PlantedMap MakePlantedMap(const Eigen::Vector2d& keypoint) {
  namespace F = torch::nn::functional;
  torch::manual_seed(3);
  PlantedMap p;
  const at::Tensor coarse = torch::randn({1, 8, 6, 8});
  const at::Tensor dense = F::interpolate(coarse, F::InterpolateFuncOptions()
                                                      .size(std::vector<int64_t>{24, 32})
                                                      .mode(torch::kBicubic)
                                                      .align_corners(false));
  p.query.width = 64;
  p.query.height = 48;
  p.query.dense = dense[0].permute({1, 2, 0}).contiguous();
  p.query.refine_px = 2;
  p.query.keypoints = torch::tensor({{float(keypoint.x()), float(keypoint.y())}});
  const at::Tensor g =
      torch::tensor({{{{float(2 * p.target.x() / 64 - 1), float(2 * p.target.y() / 48 - 1)}}}});
  p.reference =
      F::grid_sample(dense, g,
                     F::GridSampleFuncOptions().mode(torch::kBilinear).align_corners(false))
          .reshape({1, 8});
  return p;
}

TEST(Conventions, RefinementMovesAMatchedQueryPointToTheReferenceDescriptor) {
  const Eigen::Vector2d start = Eigen::Vector2d(30.7, 21.3) + Eigen::Vector2d(1.6, -1.2);
  const PlantedMap p = MakePlantedMap(start);
  const MatchPairs m = {{0, 0}};
  const auto moved = MatchedQueryPoints(p.query, p.reference, m);
  ASSERT_EQ(moved.size(), 1u);
  EXPECT_NEAR((start - p.target).norm(), 2.0, 1e-9);
  EXPECT_LT((moved[0] - p.target).norm(), 0.4) << moved[0].transpose();
  // Started on the point, it stays there.
  const PlantedMap on = MakePlantedMap(p.target);
  EXPECT_LT((MatchedQueryPoints(on.query, on.reference, m)[0] - p.target).norm(), 0.2);
  // Without the dense map the matched keypoints come back as they are.
  PlantedMap off = MakePlantedMap(start);
  off.query.dense = at::Tensor();
  const auto same = MatchedQueryPoints(off.query, off.reference, m);
  EXPECT_FLOAT_EQ(float(same[0].x()), float(start.x()));
  EXPECT_FLOAT_EQ(float(same[0].y()), float(start.y()));
  // A move is bounded by the radius along each axis (2 map pixels = 4 image pixels here).
  const Eigen::Vector2d far = p.target + Eigen::Vector2d(9, 0);
  const PlantedMap f = MakePlantedMap(far);
  const Eigen::Vector2d step = MatchedQueryPoints(f.query, f.reference, m)[0] - far;
  EXPECT_LE(step.cwiseAbs().maxCoeff(), 4.0 + 1e-6) << step.transpose();
  EXPECT_LT(step.x(), -1.0) << "it moves towards the planted point";
}

}  // namespace
}  // namespace rim::localize
