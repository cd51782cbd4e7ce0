#include "infer/eval/commands.h"

#include <CLI/CLI.hpp>
#include <spdlog/spdlog.h>
#include <torch/torch.h>

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <memory>
#include <nlohmann/json.hpp>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include "data/core/check.h"
#include "data/core/cli_checks.h"
#include "data/core/fs.h"
#include "data/core/lock.h"
#include "data/core/paths.h"
#include "data/core/progress.h"
#include "data/db/database.h"
#include "data/db/queries.h"
#include "infer/core/device.h"
#include "infer/core/image.h"
#include "infer/eval/localization.h"
#include "infer/eval/recall.h"
#include "infer/nets/encode.h"

namespace rim {
namespace {

struct EvalRetrievalCli {
  std::string db, queries, out, labels, model;
  std::vector<std::string> weights;
  int size = 322;
  int batch = 8;
};

// Global descriptors (N, dim) of `images`, `batch` at a time, as the trainers' validation encodes
// them (LoadNetworkImage at size x size, float32).
at::Tensor Encode(nets::VprModel& model, const std::vector<std::string>& images, int size,
                  int batch, c10::Device device, bool progress, const std::string& what) {
  c10::InferenceMode inference;
  std::vector<at::Tensor> chunks;
  ProgressBar bar(what, static_cast<int64_t>(images.size()), progress);
  for (size_t b0 = 0; b0 < images.size(); b0 += size_t(batch)) {
    const size_t b1 = std::min(images.size(), b0 + size_t(batch));
    std::vector<at::Tensor> x;
    for (size_t i = b0; i < b1; ++i) x.push_back(LoadNetworkImage(images[i], size, size));
    chunks.push_back(model->forward(torch::stack(x).to(device)).to(torch::kCPU, torch::kFloat));
    bar.Update(static_cast<int64_t>(b1 - b0));
  }
  bar.Finish();
  return torch::cat(chunks, 0);
}

std::vector<std::string> SplitLabels(const std::string& list) {
  std::vector<std::string> out;
  std::stringstream in(list);
  std::string item;
  while (std::getline(in, item, ',')) out.push_back(item);
  return out;
}

void AddEvalRetrievalCommand(CLI::App& app, const GlobalOptions& global) {
  auto o = std::make_shared<EvalRetrievalCli>();
  auto* c = app.add_subcommand(
      "eval-retrieval",
      "retrieval Recall@K of several retrievers over the same queries with 95 % bootstrap "
      "intervals, and paired intervals of each consecutive difference (later - earlier)");
  c->add_option("--db", o->db, "reference database folder (views.csv, area.json, images)")
      ->required();
  c->add_option("--queries", o->queries, "query folder with queries.csv (ground truth needed)")
      ->required();
  c->add_option("--weights", o->weights,
                "retriever weights (dino_salad.ckpt or ours), in order; repeat the flag: "
                "--weights start --weights stage1 --weights stage2")
      ->required();
  c->add_option("--labels", o->labels,
                "names of the models, comma-separated, one per --weights (default: the file "
                "names without extension)");
  c->add_option("--model", o->model,
                "preset of the weights' shapes when the file does not say (paper, tiny, ...)");
  c->add_option("--size", o->size, "square network input side (multiple of 14; the trainers')")
      ->capture_default_str();
  c->add_option("--batch", o->batch, "images per forward pass")->capture_default_str();
  c->add_option("--out", o->out,
                "the comparison (JSON: each model's recall with intervals, the "
                "paired differences)")
      ->required();
  c->callback([o, &global] {
    RIM_CHECK(o->size >= 14 && o->size % 14 == 0)
        << "rim eval-retrieval: --size must be a positive multiple of 14, got " << o->size;
    RIM_CHECK(o->batch >= 1) << "rim eval-retrieval: --batch must be at least 1, got " << o->batch;
    std::vector<std::string> labels;
    if (o->labels.empty()) {
      for (const auto& w : o->weights) labels.push_back(std::filesystem::path(w).stem().string());
    } else {
      labels = SplitLabels(o->labels);
      RIM_CHECK(labels.size() == o->weights.size())
          << "rim eval-retrieval: --labels names " << labels.size() << " models, --weights gives "
          << o->weights.size();
    }
    std::set<std::string> seen;
    for (const auto& l : labels) {
      RIM_CHECK(!l.empty()) << "rim eval-retrieval: an empty label in '" << o->labels << "'";
      RIM_CHECK(seen.insert(l).second)
          << "rim eval-retrieval: the label " << l << " names two models (give --labels)";
    }
    {
      std::vector<std::string> inputs = DatabaseInputs(o->db);
      const std::vector<std::string> q = DatabaseInputs(o->queries);
      inputs.insert(inputs.end(), q.begin(), q.end());
      inputs.insert(inputs.end(), o->weights.begin(), o->weights.end());
      CheckOutputsAgainstInputs("rim eval-retrieval", inputs, {o->out});
      CheckOutputsAreNotDatabaseFiles("rim eval-retrieval", {o->out});
    }
    const ReferenceDb db = ReferenceDb::Open(o->db, /*require_coordinates=*/false);
    const std::vector<QueryRow> queries = ReadQueriesCsv(o->queries + "/queries.csv");
    RIM_CHECK(!queries.empty()) << "rim eval-retrieval: " << o->queries << " has no queries";
    RIM_CHECK(!db.views().empty()) << "rim eval-retrieval: " << o->db << " has no views";
    std::vector<std::string> db_images, query_images;
    std::vector<Eigen::Vector3d> db_enu, query_enu;
    for (const ViewRow& v : db.views()) {
      db_images.push_back(db.Path(v.image));
      db_enu.push_back(db.area().EcefToEnu(v.ecef_from_cam.translation));
    }
    for (const QueryRow& q : queries) {
      RIM_CHECK(q.ecef_from_cam) << "rim eval-retrieval: query " << q.id << " has no ground truth";
      query_images.push_back(o->queries + "/" + q.image);
      query_enu.push_back(db.area().EcefToEnu(q.ecef_from_cam->translation));
    }
    const OutputLock lock = OutputLock::File(o->out, "rim eval-retrieval");
    const c10::Device device = ParseDevice(global.device);
    eval::RecallOptions ro;  // R@1/5/10 at 25 / 50 m, XY and 3D: the trainers' validation
    const int64_t k =
        std::min<int64_t>(*std::max_element(ro.ks.begin(), ro.ks.end()), int64_t(db_images.size()));
    std::vector<eval::RecallRun> runs;
    for (size_t m = 0; m < o->weights.size(); ++m) {
      nets::VprModel model = nets::BuildVprModel(o->weights[m], o->model, 0);
      model->to(device);
      const at::Tensor qd =
          Encode(model, query_images, o->size, o->batch, device, !global.quiet, "queries");
      const at::Tensor dd =
          Encode(model, db_images, o->size, o->batch, device, !global.quiet, "database");
      const at::Tensor ranked = eval::RankByInnerProduct(qd, dd, k).to(torch::kCPU);
      const auto acc = ranked.accessor<int64_t, 2>();
      std::vector<std::vector<Eigen::Vector3d>> ranked_enu(queries.size());
      for (size_t i = 0; i < queries.size(); ++i)
        for (int64_t j = 0; j < ranked.size(1); ++j) ranked_enu[i].push_back(db_enu[acc[i][j]]);
      runs.push_back({labels[m], eval::RecallHitsFromPositions(ranked_enu, query_enu, ro)});
      spdlog::info("rim eval-retrieval: {} ({}): {} queries against {} views", labels[m],
                   o->weights[m], queries.size(), db_images.size());
    }
    nlohmann::json out = eval::RecallComparison(runs);
    out["weights"] = o->weights;
    out["size"] = o->size;
    out["db"] = o->db;
    out["queries_dir"] = o->queries;
    WriteFileAtomic(o->out, out.dump(2) + "\n");
    std::printf("%s", eval::RecallComparisonMarkdown(out).c_str());
  });
}

}  // namespace

void AddEvalCommands(CLI::App& app, const GlobalOptions& global) {
  AddEvalRetrievalCommand(app, global);
  RequireFiniteFloats(app);  // no inf or NaN in any float option (data/core/cli_checks.h)
}

}  // namespace rim
