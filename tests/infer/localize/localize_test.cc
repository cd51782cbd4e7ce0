// End to end on a small synthetic world with the "sift" backend: render a reference database,
// index it, render queries off the grid with other intrinsics, localize them. PnP must land
// within a few metres; bad input (an unreadable image, a database without coordinate maps)
// gives per-query failures, never an exception, and the run goes on.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>

#include "data/core/check.h"
#include "data/core/fs.h"
#include "data/dbbuild/build.h"
#include "data/db/database.h"
#include "data/db/queries.h"
#include "data/mesh/world.h"
#include "data/render/renderer.h"
#include "data/render/sampler.h"
#include "infer/core/image.h"
#include "infer/export/exported_rim.h"
#include "infer/localize/build_index.h"
#include "infer/nets/rim_model.h"
#include "infer/localize/localizer.h"
#include "infer/localize/run.h"
#include "tests/test_util.h"

namespace rim::localize {
namespace {
namespace fs = std::filesystem;

struct World {
  Mesh mesh;
  std::unique_ptr<Renderer> renderer;
  std::string db_dir, query_dir;
  std::vector<QueryRow> queries;
};

// 3 x 3 nadir views 40 m apart, 160 m above ground; three queries between them (other yaw,
// pitch, focal length and image size) plus one whose image file is garbage.
World& TheWorld() {
  static World* world = [] {
    auto* w = new World;
    WorldOptions o = WorldPreset("urban");
    o.size_m = 240;
    o.texel_m = 0.5;
    w->mesh = MakeSyntheticWorld(o);
    w->renderer = std::make_unique<Renderer>(w->mesh, 2);
    const std::string root = test::MakeTempDir("localize-e2e");
    w->db_dir = root + "/db";
    w->query_dir = root + "/queries";
    GridOptions g;
    g.x_min = g.y_min = -40;
    g.x_max = g.y_max = 40;
    g.spacing_m = 40;
    g.altitudes_m = {560};
    g.pitches_deg = {-90};
    g.yaws_deg = {0};
    BuildOptions b;
    b.camera = PinholeCamera::FromHorizontalFov(360, 240, 60.0);
    b.image_format = "png";
    b.progress = false;
    BuildDatabase(*w->renderer, GridViews(w->mesh.area, g), w->db_dir, b);
    fs::create_directories(w->query_dir + "/images");
    const PinholeCamera qcam = PinholeCamera::FromHorizontalFov(320, 240, 66.0);
    const Eigen::Vector3d spots[] = {{6, -5, 0}, {-28, 22, 0}, {35, 33, 0}};
    const double yaws[] = {12, -20, 8};
    for (int i = 0; i < 3; ++i) {
      Geodetic at = w->mesh.area.EnuToGeodetic(spots[i]);
      at.h_m = 555 + 4 * i;
      const Rigid3d pose_h = EcefFromCamPose(at, YawPitchRoll{yaws[i], -84, 1});
      const RenderedView v = w->renderer->Render(qcam, pose_h);
      cv::Mat rgb(v.height, v.width, CV_8UC3, const_cast<uint8_t*>(v.rgb.data())), bgr;
      cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
      const std::string name = "images/q" + std::to_string(i) + ".png";
      cv::imwrite(w->query_dir + "/" + name, bgr);
      w->queries.push_back({"q" + std::to_string(i), name, qcam, pose_h});
    }
    WriteFileAtomic(w->query_dir + "/images/broken.png", "not an image");
    w->queries.push_back({"broken", "images/broken.png", qcam, w->queries[0].ecef_from_cam});
    WriteQueriesCsv(w->query_dir + "/queries.csv", w->queries);
    return w;
  }();
  return *world;
}

BackendOptions Sift() {
  BackendOptions o;
  o.kind = LocalMethod::kSift;
  o.num_keypoints = 1500;
  return o;
}

// The world's sift index in its default folder (built by the first caller, resumed after).
retrieval::DatabaseIndex SiftIndex(const World& w, const ReferenceDb& db, FeatureBackend& backend) {
  IndexOptions io;
  io.out = DefaultIndexDir(w.db_dir, "sift");
  io.part_size = 4;
  io.progress = false;
  BuildIndex(db, backend, io);
  return retrieval::DatabaseIndex::Open(io.out, backend.Identity());
}

TEST(LocalizeE2E, SiftLocalizesRenderedQueriesWithinMetres) {
  World& w = TheWorld();
  const ReferenceDb db = ReferenceDb::Open(w.db_dir);
  ASSERT_EQ(db.views().size(), 9u);
  auto backend = MakeBackend(Sift());
  IndexOptions io;
  io.out = DefaultIndexDir(w.db_dir, "sift");
  io.part_size = 4;
  io.progress = false;
  const IndexReport ir = BuildIndex(db, *backend, io);
  EXPECT_EQ(ir.parts_written, 3);
  EXPECT_EQ(BuildIndex(db, *backend, io).parts_resumed, 3);  // resumable: nothing recomputed
  const retrieval::DatabaseIndex index =
      retrieval::DatabaseIndex::Open(io.out, backend->Identity());
  LocalizeOptions lo;
  lo.top_k = 5;
  Localizer loc(*backend, db, index, lo);
  RunOptions ro;
  ro.queries_dir = w.query_dir;
  ro.out = test::MakeTempDir("localize-out") + "/results.jsonl";
  ro.progress = false;
  const auto results = RunQueries(loc, w.queries, ro);
  ASSERT_EQ(results.size(), 4u);
  for (int i = 0; i < 3; ++i) {
    const QueryResult& r = results[i];
    ASSERT_TRUE(r.ok) << r.id << ": " << r.reason;
    const double err =
        (r.ecef_from_cam.translation - w.queries[i].ecef_from_cam->translation).norm();
    const double rot =
        RotationAngle(r.ecef_from_cam.rotation, w.queries[i].ecef_from_cam->rotation) * 180 / M_PI;
    EXPECT_LT(err, 3.0) << r.id;
    EXPECT_LT(rot, 1.0) << r.id;
    EXPECT_GE(r.pnp_inliers, 30) << r.id;
    EXPECT_LT(r.reprojection_rmse_px, 4.0) << r.id;
    // The retrieval list keeps retrieval_depth (10, clamped to the 9 views) for Recall@10; the
    // first top_k = 5 are matched and re-ranked, the rest follow in retrieval order.
    ASSERT_EQ(r.retrieved.size(), 9u);
    ASSERT_EQ(r.reranked.size(), 9u);
    for (int j = 0; j < 9; ++j) {
      EXPECT_EQ(r.retrieved[j].verified, j < 5) << r.id << " candidate " << j;
      EXPECT_EQ(r.reranked[j].verified, j < 5) << r.id << " re-ranked " << j;
      if (j >= 5) {
        EXPECT_EQ(r.reranked[j].view, r.retrieved[j].view);
      }
    }
    // The reject-option inputs: the Top-1's fundamental inliers and the PnP inlier ratio.
    EXPECT_EQ(r.verified_inliers, r.reranked[0].inliers);
    EXPECT_TRUE(r.pnp_ran);
    EXPECT_GT(r.pnp_inlier_ratio(), 0.5) << r.id;
    EXPECT_LE(r.pnp_inlier_ratio(), 1.0) << r.id;
    EXPECT_GT(r.times.preprocess_ms, 0.0);  // the resize is timed, inside the encode
    EXPECT_LT(r.times.preprocess_ms, r.times.encode_ms);
    EXPECT_LT(r.times.paper_ms(), r.times.total_ms());
    // Re-ranked Top-1 is the nearest grid view (the query sits within 20 m of it).
    const Eigen::Vector3d q_enu = db.area().EcefToEnu(w.queries[i].ecef_from_cam->translation);
    const Eigen::Vector3d v_enu =
        db.area().EcefToEnu(db.views()[r.reranked[0].view].ecef_from_cam.translation);
    EXPECT_LT((q_enu - v_enu).head<2>().norm(), 25.0) << r.id;
    EXPECT_GE(r.reranked[0].inliers, r.reranked[1].inliers);
    EXPECT_NEAR(r.attitude.pitch_deg, -84, 1.0);
  }
  EXPECT_FALSE(results[3].ok);
  EXPECT_NE(results[3].reason.find("unreadable image"), std::string::npos) << results[3].reason;
  // One JSON line per query, readable back.
  std::ifstream in(ro.out);
  std::string line;
  int lines = 0;
  while (std::getline(in, line)) {
    const QueryResult back = FromJsonLine(line);
    EXPECT_EQ(back.id, results[lines].id);
    EXPECT_EQ(back.ok, results[lines].ok);
    EXPECT_EQ(back.verified_inliers, results[lines].verified_inliers);
    const auto j = nlohmann::json::parse(line);
    EXPECT_EQ(j.at("verified_inliers").get<int>(), results[lines].verified_inliers);
    EXPECT_DOUBLE_EQ(j.at("pnp").at("inlier_ratio").get<double>(),
                     results[lines].pnp_inlier_ratio());
    EXPECT_TRUE(j.at("times_ms").contains("paper_protocol"));
    if (back.ok) {
      EXPECT_LT((back.ecef_from_cam.translation - results[lines].ecef_from_cam.translation).norm(),
                1e-6);
    }
    ++lines;
  }
  EXPECT_EQ(lines, 4);
  // Ground truth gives the metrics: every posed query within 5 m / 5 deg.
  std::vector<eval::PoseRecord> records;
  for (const auto& r : results) records.push_back(ToPoseRecord(r, db));
  const eval::LocalizationMetrics m = eval::ComputeLocalizationMetrics(records);
  EXPECT_DOUBLE_EQ(m.solver_return, 0.75);
  EXPECT_DOUBLE_EQ(m.joint.at("5m/5deg"), 0.75);
  EXPECT_DOUBLE_EQ(m.reranked.at("R@1/25m/xy"), 0.75);  // the unreadable query has no candidates
}

TEST(LocalizeE2E, PnpStressSwitchesDegradeGracefully) {
  World& w = TheWorld();
  const ReferenceDb db = ReferenceDb::Open(w.db_dir);
  auto backend = MakeBackend(Sift());
  const retrieval::DatabaseIndex index = SiftIndex(w, db, *backend);
  LocalizeOptions clean;
  clean.top_k = 3;
  Localizer base(*backend, db, index, clean);
  const QueryRow& q = w.queries[0];
  const QueryResult r0 = base.Localize(q.id, w.query_dir + "/" + q.image, q.camera);
  ASSERT_TRUE(r0.ok) << r0.reason;
  // Wrong pairings: half of the 2D-3D pairs permuted; retrieval and matching are unchanged.
  LocalizeOptions wrong = clean;
  wrong.wrong_pair_fraction = 0.5;
  Localizer lw(*backend, db, index, wrong);
  const QueryResult rw = lw.Localize(q.id, w.query_dir + "/" + q.image, q.camera);
  EXPECT_EQ(rw.reranked[0].view, r0.reranked[0].view);
  EXPECT_EQ(rw.correspondences, r0.correspondences);
  ASSERT_TRUE(rw.ok) << rw.reason;
  EXPECT_LT(rw.pnp_inliers, r0.pnp_inliers * 0.7);
  EXPECT_LT((rw.ecef_from_cam.translation - q.ecef_from_cam->translation).norm(), 5.0);
  // Every pair wrong (each query point gets another one's 3D point): PnP runs on the same number
  // of pairs, finds no 12 consistent ones and reports that as the query's failure, never a throw.
  wrong.wrong_pair_fraction = 1.0;
  wrong.pnp.min_inliers = 12;
  Localizer lw1(*backend, db, index, wrong);
  const QueryResult rw1 = lw1.Localize(q.id, w.query_dir + "/" + q.image, q.camera);
  EXPECT_TRUE(rw1.pnp_ran);
  EXPECT_EQ(rw1.correspondences, r0.correspondences);
  EXPECT_FALSE(rw1.ok) << "a pose from only wrong pairs, with " << rw1.pnp_inliers << " inliers";
  EXPECT_EQ(rw1.reason.rfind("pnp: ", 0), 0u) << rw1.reason;
  EXPECT_LT(rw1.pnp_inliers, 12);
  // Coordinate noise raises the reprojection error.
  LocalizeOptions noisy = clean;
  noisy.coord_noise_px = 3.0;
  Localizer ln(*backend, db, index, noisy);
  const QueryResult rn = ln.Localize(q.id, w.query_dir + "/" + q.image, q.camera);
  ASSERT_TRUE(rn.ok) << rn.reason;
  EXPECT_GT(rn.reprojection_rmse_px, r0.reprojection_rmse_px);
  // Image-level switches run the whole pipeline.
  LocalizeOptions occl = clean;
  occl.occlusion_fraction = 0.3;
  occl.rgb_noise_sigma = 10;
  Localizer lo(*backend, db, index, occl);
  const QueryResult ro = lo.Localize(q.id, w.query_dir + "/" + q.image, q.camera);
  // A third of the image hidden and sensor noise: SIFT still finds the right view and the pose,
  // from fewer correspondences than the clean image.
  ASSERT_TRUE(ro.ok) << ro.reason;
  EXPECT_EQ(ro.reranked[0].view, r0.reranked[0].view);
  EXPECT_LT(ro.correspondences, r0.correspondences);
  EXPECT_LT((ro.ecef_from_cam.translation - q.ecef_from_cam->translation).norm(), 5.0);
}

// The approximate Top-K (HNSW graph of rim index --ann) retrieves what the exact search does on
// this small database, and the localizer gives the same poses from it.
TEST(LocalizeE2E, ApproximateIndexGivesTheExactCandidates) {
  if (!retrieval::AnnAvailable()) GTEST_SKIP() << "built without FAISS";
  World& w = TheWorld();
  const ReferenceDb db = ReferenceDb::Open(w.db_dir);
  auto backend = MakeBackend(Sift());
  IndexOptions io;
  io.out = test::MakeTempDir("localize-ann") + "/index-sift";
  io.progress = false;
  BuildIndex(db, *backend, io);
  const retrieval::DatabaseIndex index =
      retrieval::DatabaseIndex::Open(io.out, backend->Identity());
  retrieval::AnnIndex::Build(index.global()).Save(retrieval::AnnPath(io.out));
  LocalizeOptions exact;
  exact.top_k = 5;
  LocalizeOptions approx = exact;
  approx.ann_path = retrieval::AnnPath(io.out);
  Localizer le(*backend, db, index, exact), la(*backend, db, index, approx);
  for (int i = 0; i < 3; ++i) {
    const QueryRow& q = w.queries[i];
    const QueryResult re = le.Localize(q.id, w.query_dir + "/" + q.image, q.camera);
    const QueryResult ra = la.Localize(q.id, w.query_dir + "/" + q.image, q.camera);
    ASSERT_EQ(re.retrieved.size(), ra.retrieved.size()) << q.id;
    for (size_t j = 0; j < re.retrieved.size(); ++j)
      EXPECT_EQ(re.retrieved[j].view, ra.retrieved[j].view) << q.id;
    EXPECT_EQ(re.ok, ra.ok);
    EXPECT_LT((re.ecef_from_cam.translation - ra.ecef_from_cam.translation).norm(), 1e-6);
  }
  // A graph of another database is refused when the localizer starts.
  retrieval::AnnIndex::Build(torch::randn({4, index.global().size(1)}))
      .Save(retrieval::AnnPath(io.out));
  EXPECT_THROW(Localizer(*backend, db, index, approx), rim::Error);
}

TEST(LocalizeE2E, IndexRefusesAnImageOfAnotherSizeThanDeclared) {
  World& w = TheWorld();
  const std::string copy = test::MakeTempDir("localize-badsize") + "/db";
  fs::create_directories(copy);
  fs::copy_file(w.db_dir + "/views.csv", copy + "/views.csv");
  fs::copy_file(w.db_dir + "/area.json", copy + "/area.json");
  fs::copy(w.db_dir + "/images", copy + "/images", fs::copy_options::recursive);
  fs::copy(w.db_dir + "/coords", copy + "/coords", fs::copy_options::recursive);
  const ReferenceDb db = ReferenceDb::Open(copy);
  const ViewRow& row = db.views()[1];
  cv::Mat img = cv::imread(db.Path(row.image), cv::IMREAD_COLOR), half;
  cv::resize(img, half, cv::Size(img.cols / 2, img.rows / 2));
  cv::imwrite(db.Path(row.image), half);
  auto backend = MakeBackend(Sift());
  IndexOptions io;
  io.out = copy + "/index-sift";
  io.progress = false;
  std::string e;
  try {
    BuildIndex(db, *backend, io);
  } catch (const rim::Error& err) {
    e = err.what();
  }
  EXPECT_NE(e.find("view " + row.id), std::string::npos) << e;
  EXPECT_NE(e.find("but views.csv declares " + std::to_string(row.camera.width) + "x" +
                   std::to_string(row.camera.height)),
            std::string::npos)
      << e;
  fs::remove_all(fs::path(copy).parent_path());
}

TEST(LocalizeE2E, MissingCoordinateMapsFailPerQuery) {
  World& w = TheWorld();
  // A copy of the database without its coordinate maps (the index is the original's).
  const std::string copy = test::MakeTempDir("localize-nocoords") + "/db";
  fs::create_directories(copy);
  fs::copy_file(w.db_dir + "/views.csv", copy + "/views.csv");
  fs::copy_file(w.db_dir + "/area.json", copy + "/area.json");
  fs::copy(w.db_dir + "/images", copy + "/images", fs::copy_options::recursive);
  EXPECT_THROW(ReferenceDb::Open(copy), rim::Error);
  const ReferenceDb db = ReferenceDb::Open(copy, /*require_coordinates=*/false);
  auto backend = MakeBackend(Sift());
  IndexOptions io;
  io.out = copy + "/index-sift";
  io.progress = false;
  BuildIndex(db, *backend, io);
  const retrieval::DatabaseIndex index =
      retrieval::DatabaseIndex::Open(io.out, backend->Identity());
  Localizer loc(*backend, db, index, LocalizeOptions{});
  RunOptions ro;
  ro.queries_dir = w.query_dir;
  ro.progress = false;
  const auto results = RunQueries(loc, w.queries, ro);
  ASSERT_EQ(results.size(), 4u);
  for (int i = 0; i < 3; ++i) {
    EXPECT_FALSE(results[i].ok);
    EXPECT_NE(results[i].reason.find("missing coordinate map"), std::string::npos)
        << results[i].reason;
    EXPECT_FALSE(results[i].reranked.empty());  // retrieval and re-ranking still reported
  }
  // An index built by another backend configuration is refused.
  BackendOptions other = Sift();
  other.num_keypoints = 100;
  EXPECT_THROW(retrieval::DatabaseIndex::Open(io.out, MakeBackend(other)->Identity()), rim::Error);
}

// The learned backends plug into the same pipeline: tiny random-init models (no accuracy claim),
// 112 x 112 inputs. Keypoints land inside the image, the index refuses the other backend.
void RunLearnedBackend(const BackendOptions& o) {
  World& w = TheWorld();
  const ReferenceDb db = ReferenceDb::Open(w.db_dir);
  auto backend = MakeBackend(o);
  const std::string dir = test::MakeTempDir("localize-" + LocalMethodName(o.kind)) + "/index";
  IndexOptions io;
  io.out = dir;
  io.progress = false;
  io.half_descriptors = true;
  BuildIndex(db, *backend, io);
  const retrieval::DatabaseIndex index = retrieval::DatabaseIndex::Open(dir, backend->Identity());
  EXPECT_THROW(retrieval::DatabaseIndex::Open(dir, MakeBackend(Sift())->Identity()), rim::Error);
  const retrieval::ViewFeatures v = index.View(0);
  ASSERT_EQ(v.keypoints.size(0), o.num_keypoints);
  EXPECT_EQ(v.descriptors.size(1), 256);
  EXPECT_GE(v.keypoints.min().item<float>(), 0.0f);
  EXPECT_LE(v.keypoints.select(1, 0).max().item<float>(), 360.0f);
  EXPECT_LE(v.keypoints.select(1, 1).max().item<float>(), 240.0f);
  LocalizeOptions lo;
  lo.top_k = 3;
  lo.retrieval_depth = 0;  // the retrieval list is the Top-K
  Localizer loc(*backend, db, index, lo);
  const QueryRow& q = w.queries[0];
  const QueryResult r = loc.Localize(q.id, w.query_dir + "/" + q.image, q.camera);
  // Every stage runs: three candidates matched and verified, re-ranked by their inliers, and PnP
  // called on the Top-1's correspondences.
  ASSERT_EQ(r.retrieved.size(), 3u);
  ASSERT_EQ(r.reranked.size(), 3u);
  for (int j = 0; j < 3; ++j) EXPECT_TRUE(r.reranked[j].verified) << j;
  EXPECT_GE(r.reranked[0].inliers, r.reranked[1].inliers);
  EXPECT_GE(r.reranked[1].inliers, r.reranked[2].inliers);
  EXPECT_EQ(r.verified_inliers, r.reranked[0].inliers);
  EXPECT_TRUE(r.pnp_ran) << r.reason;
  // PnP gets the Top-1's fundamental inliers that have a coordinate (all its matches when the
  // verification found none): never more than those.
  const Candidate& top1 = r.reranked[0];
  EXPECT_LE(r.correspondences, top1.inliers > 0 ? top1.inliers : top1.matches);
  EXPECT_LE(r.correspondences, o.num_keypoints);
  // Random weights give no pose; the query's failure is PnP's and says so.
  EXPECT_FALSE(r.ok) << "random weights localized the query";
  EXPECT_EQ(r.reason.rfind("pnp: ", 0), 0u) << r.reason;
  EXPECT_GT(r.times.encode_ms, 0.0);
  EXPECT_GT(r.times.matching_ms, 0.0);
}

TEST(LearnedBackends, RimSharedForward) {
  BackendOptions o;
  o.kind = LocalMethod::kRim;
  o.rim_preset = "tiny";
  o.height = o.width = 112;
  o.num_keypoints = 128;
  RunLearnedBackend(o);
}

// The localizer runs from the frozen archive of `rim export` or from the checkpoint it was made
// from, with the same features and the same result.
TEST(LearnedBackends, ExportedArchiveGivesTheCheckpointsResults) {
  World& w = TheWorld();
  const ReferenceDb db = ReferenceDb::Open(w.db_dir);
  const std::string dir = test::MakeTempDir("localize-archive");
  nets::RimModelSources src;
  src.preset = "tiny";
  src.seed = 5;
  nets::RimModel model = nets::BuildRimModel(src);
  model->eval();
  nets::SaveRimModel(model, dir + "/model.safetensors");
  deploy::ExportOptions eo;
  eo.height = eo.width = 112;
  eo.num_keypoints = 64;
  deploy::ExportRimModel(model, eo, dir + "/model.pt");

  BackendOptions a;
  a.kind = LocalMethod::kRim;
  a.rim_model = dir + "/model.safetensors";
  a.height = a.width = 112;
  a.num_keypoints = 64;
  BackendOptions b = a;
  b.rim_model = dir + "/model.pt";
  b.height = b.width = 56;  // the archive fixes its own size and keypoints
  b.num_keypoints = 10;
  auto from_checkpoint = MakeBackend(a), from_archive = MakeBackend(b);
  const QueryRow& q = w.queries[0];
  const at::Tensor rgb = ReadImageRgb(w.query_dir + "/" + q.image);
  const ImageFeatures fa = from_checkpoint->Extract(rgb), fb = from_archive->Extract(rgb);
  EXPECT_LT((fa.global - fb.global).abs().max().item<float>(), 1e-5f);
  EXPECT_TRUE(at::equal(fa.keypoints, fb.keypoints));
  EXPECT_LT((fa.descriptors - fb.descriptors).abs().max().item<float>(), 1e-5f);

  // Whole pipeline: same candidates, same verified inliers.
  IndexOptions io;
  io.progress = false;
  io.out = dir + "/index-a";
  BuildIndex(db, *from_checkpoint, io);
  io.out = dir + "/index-b";
  BuildIndex(db, *from_archive, io);
  const auto ia = retrieval::DatabaseIndex::Open(dir + "/index-a", from_checkpoint->Identity());
  const auto ib = retrieval::DatabaseIndex::Open(dir + "/index-b", from_archive->Identity());
  LocalizeOptions lo;
  lo.top_k = 3;
  Localizer la(*from_checkpoint, db, ia, lo), lb(*from_archive, db, ib, lo);
  const QueryResult ra = la.Localize(q.id, w.query_dir + "/" + q.image, q.camera);
  const QueryResult rb = lb.Localize(q.id, w.query_dir + "/" + q.image, q.camera);
  ASSERT_EQ(ra.retrieved.size(), rb.retrieved.size());
  for (size_t i = 0; i < ra.retrieved.size(); ++i) {
    EXPECT_EQ(ra.retrieved[i].view, rb.retrieved[i].view);
    EXPECT_EQ(ra.retrieved[i].inliers, rb.retrieved[i].inliers);
  }
  EXPECT_EQ(ra.ok, rb.ok);
  // Not an archive of ours: a clear error naming the file.
  const std::string bad = dir + "/broken.pt";
  WriteFileAtomic(bad, "not a zip");
  b.rim_model = bad;
  EXPECT_THROW(MakeBackend(b), rim::Error);
}

TEST(LearnedBackends, SeparateRetrieverAndDedode) {
  BackendOptions o;
  o.kind = LocalMethod::kSeparate;
  o.retriever_model = "tiny";
  o.height = o.width = 112;
  o.num_keypoints = 128;
  RunLearnedBackend(o);
}

// bf16 autocast: the same features up to bfloat16 rounding (global descriptor cosine > 0.99,
// float32 outputs), and an identity of its own so an fp32 index refuses bf16 queries.
TEST(LearnedBackends, Bfloat16PrecisionKeepsFeaturesAndSeparatesIndexes) {
  World& w = TheWorld();
  const at::Tensor rgb = ReadImageRgb(w.query_dir + "/" + w.queries[0].image);
  for (const LocalMethod kind : {LocalMethod::kRim, LocalMethod::kSeparate}) {
    SCOPED_TRACE(LocalMethodName(kind));
    BackendOptions a;
    a.kind = kind;
    a.rim_preset = "tiny";
    a.retriever_model = "tiny";
    a.height = a.width = 112;
    a.num_keypoints = 64;
    BackendOptions b = a;
    b.precision = Precision::kBFloat16;
    auto fp32 = MakeBackend(a), bf16 = MakeBackend(b);
    const ImageFeatures fa = fp32->Extract(rgb), fb = bf16->Extract(rgb);
    EXPECT_EQ(fb.global.scalar_type(), torch::kFloat32);
    EXPECT_EQ(fb.descriptors.scalar_type(), torch::kFloat32);
    EXPECT_GT((fa.global * fb.global).sum().item<float>(), 0.99f);
    EXPECT_GT((fa.global - fb.global).abs().max().item<float>(), 0.0f);  // really computed in bf16
    EXPECT_NE(fp32->Identity().fingerprint, bf16->Identity().fingerprint);
  }
}

TEST(Perturbations, OcclusionAndNoise) {
  const at::Tensor img = torch::ones({3, 10, 20});
  const at::Tensor o = OccludeCentre(img, 0.25);  // a centred 5 x 10 rectangle
  EXPECT_NEAR(o[0][5][10].item<float>(), 0.485f, 1e-6);
  EXPECT_EQ(o[0][0][0].item<float>(), 1.0f);
  EXPECT_EQ((o[1] != 1).sum().item<int64_t>(), 50);
  const at::Tensor n = AddRgbNoise(torch::full({3, 50, 50}, 0.5f), 25.5, 3);
  EXPECT_NEAR(n.std().item<double>(), 0.1, 0.01);
  EXPECT_TRUE(at::equal(n, AddRgbNoise(torch::full({3, 50, 50}, 0.5f), 25.5, 3)));
}

TEST(Keypoints, NormalisedToPixelsUsesPixelCentres) {
  // Column 0 and W-1 of a 4-wide net input map to pixel centres 0.5 and 3.5, scaled to 8 wide.
  const at::Tensor kp = torch::tensor({{-0.75f, -0.5f}, {0.75f, 0.5f}});
  const at::Tensor px = NormalizedToPixels(kp, 8, 4);
  EXPECT_FLOAT_EQ(px[0][0].item<float>(), 1.0f);  // (0.5 of 4) * 2
  EXPECT_FLOAT_EQ(px[1][0].item<float>(), 7.0f);
  EXPECT_FLOAT_EQ(px[0][1].item<float>(), 1.0f);  // y: rows of a 2-high input, 4 high image
}

// The paper's defaults: Top-5, no gate. A gate (--min-inliers) above every candidate's inlier
// count refuses the pose with the reason; without it the same query is solved.
TEST(LocalizeE2E, AlwaysSolvesByDefaultAndGatesOnlyWhenAsked) {
  const LocalizeOptions defaults;
  EXPECT_EQ(defaults.top_k, 5);
  EXPECT_EQ(defaults.min_verified_inliers, 0);
  World& w = TheWorld();
  const ReferenceDb db = ReferenceDb::Open(w.db_dir);
  auto backend = MakeBackend(Sift());
  const retrieval::DatabaseIndex index = SiftIndex(w, db, *backend);
  const QueryRow& q = w.queries[1];
  Localizer solve(*backend, db, index, defaults);
  const QueryResult r = solve.Localize(q.id, w.query_dir + "/" + q.image, q.camera);
  ASSERT_TRUE(r.ok) << r.reason;
  ASSERT_GT(r.verified_inliers, 0);
  LocalizeOptions gated = defaults;
  gated.min_verified_inliers = r.verified_inliers + 1;
  Localizer gate(*backend, db, index, gated);
  const QueryResult g = gate.Localize(q.id, w.query_dir + "/" + q.image, q.camera);
  EXPECT_FALSE(g.ok);
  EXPECT_FALSE(g.pnp_ran);
  EXPECT_EQ(g.verified_inliers, r.verified_inliers);
  EXPECT_NE(g.reason.find("--min-inliers"), std::string::npos) << g.reason;
  gated.min_verified_inliers = r.verified_inliers;  // exactly enough
  Localizer pass(*backend, db, index, gated);
  EXPECT_TRUE(pass.Localize(q.id, w.query_dir + "/" + q.image, q.camera).ok);
}

// The paper's 8 px are pixels of a query resized to 322 px; the localizer scales them to each
// query (threshold_side), and threshold_side = 0 takes them as the query's own pixels.
TEST(LocalizeE2E, ThresholdsArePixelsAtTheReferenceSideAndScaleToTheQuery) {
  EXPECT_NEAR(verify::ScaledThresholdPx(8, 224, 168, 322), 8.0 * 224 / 322, 1e-12);  // 5.57 px
  EXPECT_DOUBLE_EQ(verify::ScaledThresholdPx(8, 322, 322, 322), 8.0);
  EXPECT_DOUBLE_EQ(verify::ScaledThresholdPx(8, 100, 644, 322), 16.0);  // the longer side
  EXPECT_DOUBLE_EQ(verify::ScaledThresholdPx(8, 224, 168, 0), 8.0);
  const LocalizeOptions defaults;
  EXPECT_DOUBLE_EQ(defaults.threshold_side, 322.0);
  EXPECT_DOUBLE_EQ(defaults.fundamental.threshold_px, 8.0);
  EXPECT_DOUBLE_EQ(defaults.pnp.reprojection_px, 8.0);
  World& w = TheWorld();
  const ReferenceDb db = ReferenceDb::Open(w.db_dir);
  auto backend = MakeBackend(Sift());
  const retrieval::DatabaseIndex index = SiftIndex(w, db, *backend);
  const QueryRow& q = w.queries[1];
  const cv::Mat image = cv::imread(w.query_dir + "/" + q.image);
  ASSERT_FALSE(image.empty());
  ASSERT_NE(std::max(image.cols, image.rows), 322);  // so that scaling changes the thresholds
  auto run = [&](const LocalizeOptions& o) {
    Localizer loc(*backend, db, index, o);
    return loc.Localize(q.id, w.query_dir + "/" + q.image, q.camera);
  };
  const QueryResult scaled = run(defaults);
  // The same thresholds given in the query's own pixels give the same candidates and pose.
  LocalizeOptions absolute = defaults;
  absolute.threshold_side = 0;
  absolute.fundamental.threshold_px = verify::ScaledThresholdPx(8, image.cols, image.rows, 322);
  absolute.pnp.reprojection_px = absolute.fundamental.threshold_px;
  const QueryResult same = run(absolute);
  ASSERT_TRUE(scaled.ok) << scaled.reason;
  ASSERT_TRUE(same.ok) << same.reason;
  ASSERT_EQ(same.reranked.size(), scaled.reranked.size());
  for (size_t i = 0; i < scaled.reranked.size(); ++i)
    EXPECT_EQ(same.reranked[i].inliers, scaled.reranked[i].inliers) << i;
  EXPECT_EQ(same.pnp_inliers, scaled.pnp_inliers);
  EXPECT_LT((same.ecef_from_cam.translation - scaled.ecef_from_cam.translation).norm(), 1e-9);
  // A threshold far below the scaled one keeps fewer fundamental inliers: the option takes effect.
  LocalizeOptions tight = defaults;
  tight.fundamental.threshold_px = 0.05;
  const QueryResult t = run(tight);
  EXPECT_LT(t.verified_inliers, scaled.verified_inliers);
  LocalizeOptions bad = defaults;
  bad.threshold_side = -1;
  EXPECT_THROW(bad.Check(), Error);
}

// The latency runs time a deterministic, evenly spread sample of the queries.
TEST(Latency, SampleIsEvenlySpreadAndCycles) {
  EXPECT_EQ(LatencySample(10, 5), (std::vector<size_t>{0, 2, 4, 6, 8}));
  EXPECT_EQ(LatencySample(3, 5), (std::vector<size_t>{0, 1, 2, 0, 1}));
  EXPECT_EQ(LatencySample(200, 100).back(), 198u);
  EXPECT_THROW(LatencySample(0, 5), rim::Error);
  EXPECT_THROW(LatencySample(5, 0), rim::Error);
}

// MeasureLatency: warm-ups, then the sample; the paper figure is below the end-to-end total.
TEST(Latency, MeasuresBothProtocolsPerK) {
  World& w = TheWorld();
  const ReferenceDb db = ReferenceDb::Open(w.db_dir);
  auto backend = MakeBackend(Sift());
  const retrieval::DatabaseIndex index = SiftIndex(w, db, *backend);
  Localizer loc(*backend, db, index, LocalizeOptions{});
  const std::vector<QueryRow> three(w.queries.begin(), w.queries.begin() + 3);
  const auto lat = MeasureLatency(loc, three, w.query_dir, {1, 3}, 1, 4, false);
  ASSERT_EQ(lat.size(), 2u);
  for (const auto& l : lat) {
    EXPECT_EQ(l.queries, 4);
    EXPECT_EQ(l.warmup, 1);
    EXPECT_GT(l.paper_mean, 0);
    EXPECT_GT(l.median.pnp, 0);
    EXPECT_GE(l.median.preprocess, 0);
  }
  EXPECT_EQ(loc.options().top_k, 5);  // restored
  EXPECT_EQ(loc.options().retrieval_depth, 10);
  EXPECT_THROW(MeasureLatency(loc, three, w.query_dir, {0}, 1, 4, false), rim::Error);
}

}  // namespace
}  // namespace rim::localize
