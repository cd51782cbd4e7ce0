// rim eval-retrieval (infer/eval/commands.h) on a small rendered world with random tiny retrievers:
// the comparison file holds each model's recall with its interval and the paired differences of
// consecutive models (a model against itself differs by exactly 0 on every resample), its recall
// is the trainers' validation definition (eval::RecallFromRanking), and bad command lines are
// refused naming the problem.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "data/core/fs.h"
#include "data/dbbuild/build.h"
#include "data/db/database.h"
#include "data/db/queries.h"
#include "data/mesh/world.h"
#include "data/render/renderer.h"
#include "data/render/sampler.h"
#include "infer/core/image.h"
#include "infer/eval/commands.h"
#include "infer/eval/recall.h"
#include "infer/nets/encode.h"
#include "tests/cli_util.h"
#include "tests/test_util.h"

namespace rim {
namespace {
namespace fs = std::filesystem;

#define EXPECT_HAS(text, words) \
  EXPECT_NE((text).find(words), std::string::npos) << "message: " << (text)

struct World {
  std::string db, queries;
};

// 3 x 3 nadir views 40 m apart; four queries between them (rendered views, ground truth kept).
const World& TheWorld() {
  static const World* world = [] {
    auto* w = new World;
    const std::string root = test::MakeTempDir("eval-retrieval");
    w->db = root + "/db";
    w->queries = root + "/queries";
    WorldOptions o = WorldPreset("urban");
    o.size_m = 200;
    o.texel_m = 0.5;
    const Mesh mesh = MakeSyntheticWorld(o);
    Renderer renderer(mesh, 2);
    GridOptions g;
    g.x_min = g.y_min = -40;
    g.x_max = g.y_max = 40;
    g.spacing_m = 40;
    g.altitudes_m = {560};
    g.pitches_deg = {-90};
    g.yaws_deg = {0};
    BuildOptions b;
    b.camera = PinholeCamera::FromHorizontalFov(160, 120, 60.0);
    b.image_format = "png";
    b.progress = false;
    BuildDatabase(renderer, GridViews(mesh.area, g), w->db, b);
    // The queries: the database's own renderings of four views, under another name.
    const ReferenceDb db = ReferenceDb::Open(w->db);
    fs::create_directories(w->queries + "/images");
    std::vector<QueryRow> rows;
    for (int i : {0, 2, 4, 8}) {
      const ViewRow& v = db.views()[i];
      const std::string name = "images/q" + std::to_string(i) + ".png";
      fs::copy_file(db.Path(v.image), w->queries + "/" + name);
      rows.push_back({"q" + std::to_string(i), name, v.camera, v.ecef_from_cam});
    }
    WriteQueriesCsv(w->queries + "/queries.csv", rows);
    return w;
  }();
  return *world;
}

std::string EvalRetrievalError(const std::vector<std::string>& args) {
  return test::CommandError(&AddEvalCommands, args);
}

TEST(EvalRetrieval, ComparesModelsOverTheSameQueries) {
  const World& w = TheWorld();
  const std::string dir = test::MakeTempDir("eval-retrieval-out");
  // Random tiny retrievers (empty weights: --model's random init, seed 0): the same model twice,
  // so the paired difference is 0 on every resample.
  const std::string out = dir + "/paired.json";
  ASSERT_EQ(EvalRetrievalError({"eval-retrieval", "--db", w.db, "--queries", w.queries, "--weights",
                                "", "--weights", "", "--labels", "a,b", "--model", "tiny", "--size",
                                "56", "--batch", "16", "--out", out}),
            "");
  const nlohmann::json c = nlohmann::json::parse(ReadFileToString(out));
  EXPECT_EQ(c["queries"], 4);
  ASSERT_EQ(c["models"].size(), 2u);
  EXPECT_EQ(c["models"][0]["label"], "a");
  ASSERT_EQ(c["differences"].size(), 1u);
  EXPECT_EQ(c["differences"][0]["a"], "a");
  EXPECT_EQ(c["differences"][0]["b"], "b");
  EXPECT_EQ(c["models"][0]["recall"].size(), 12u);  // R@1/5/10 at 25 / 50 m, XY and 3D
  for (const auto& [key, d] : c["differences"][0]["recall"].items()) {
    EXPECT_EQ(d["value"].get<double>(), 0.0) << key;
    EXPECT_EQ(d["lo"].get<double>(), 0.0) << key;
    EXPECT_EQ(d["hi"].get<double>(), 0.0) << key;
  }
  // The recall is the trainers' validation figure (RecallFromRanking over the same descriptors).
  nets::VprModel model = nets::BuildVprModel("", "tiny", 0);
  const ReferenceDb db = ReferenceDb::Open(w.db);
  const std::vector<QueryRow> queries = ReadQueriesCsv(w.queries + "/queries.csv");
  std::vector<at::Tensor> qi, di;
  std::vector<Eigen::Vector3d> q_enu, d_enu;
  for (const auto& q : queries) {
    qi.push_back(LoadNetworkImage(w.queries + "/" + q.image, 56, 56));
    q_enu.push_back(db.area().EcefToEnu(q.ecef_from_cam->translation));
  }
  for (const auto& v : db.views()) {
    di.push_back(LoadNetworkImage(db.Path(v.image), 56, 56));
    d_enu.push_back(db.area().EcefToEnu(v.ecef_from_cam.translation));
  }
  torch::NoGradGuard no_grad;
  const at::Tensor ranked = eval::RankByInnerProduct(model->forward(torch::stack(qi)),
                                                     model->forward(torch::stack(di)), 10);
  const eval::RecallTable expected = eval::RecallFromRanking(ranked, q_enu, d_enu);
  ASSERT_EQ(expected.size(), 12u);
  for (const auto& [key, value] : expected)
    EXPECT_NEAR(c["models"][0]["recall"][key]["value"].get<double>(), value, 1e-12) << key;
}

TEST(EvalRetrieval, BadCommandLinesAreRefused) {
  const World& w = TheWorld();
  const std::string out = test::MakeTempDir("eval-retrieval-bad") + "/paired.json";
  const std::vector<std::string> base = {
      "eval-retrieval", "--db",   w.db, "--queries", w.queries, "--model",
      "tiny",           "--size", "56", "--out",     out};
  auto with = [&](std::vector<std::string> more) {
    std::vector<std::string> args = base;
    args.insert(args.end(), more.begin(), more.end());
    return EvalRetrievalError(args);
  };
  EXPECT_HAS(with({"--weights", "", "--weights", "", "--labels", "a"}),
             "--labels names 1 models, --weights gives 2");
  EXPECT_HAS(with({"--weights", "", "--weights", "", "--labels", "a,a"}),
             "the label a names two models");
  EXPECT_HAS(with({"--weights", "", "--weights", ""}), "an empty label");
  EXPECT_HAS(EvalRetrievalError({"eval-retrieval", "--db", w.db, "--queries", w.queries,
                                 "--weights", "", "--labels", "a", "--size", "50", "--out", out}),
             "--size must be a positive multiple of 14, got 50");
  EXPECT_HAS(
      EvalRetrievalError({"eval-retrieval", "--db", w.db, "--queries", w.queries, "--weights", "",
                          "--labels", "a", "--out", w.queries + "/queries.csv"}),
      "is its input");
  EXPECT_FALSE(fs::exists(out));
}

}  // namespace
}  // namespace rim
