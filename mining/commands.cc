#include "mining/commands.h"

#include <CLI/CLI.hpp>
#include <torch/torch.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <iostream>
#include <map>
#include <nlohmann/json.hpp>

#include "data/core/check.h"
#include "data/core/cli_checks.h"
#include "data/core/fs.h"
#include "data/core/lock.h"
#include "data/core/paths.h"
#include "data/core/progress.h"
#include "infer/core/device.h"
#include "mining/gallery.h"
#include "mining/hard_negatives.h"
#include "train/retriever.h"

namespace rim {
namespace fs = std::filesystem;
namespace {

using mining::DbImages;
using mining::Gallery;
using mining::QueryImages;

void AddMineCommand(CLI::App& app, const GlobalOptions& global) {
  auto* c = app.add_subcommand(
      "mine", "one-shot hard-negative mining with the Stage-1 model (Algorithm A.1)");
  auto weights = std::make_shared<std::string>(), queries = std::make_shared<std::string>();
  auto gallery = std::make_shared<std::vector<std::string>>();
  auto out = std::make_shared<std::string>();
  auto o = std::make_shared<mining::MiningOptions>();
  auto size = std::make_shared<int>(322);
  c->add_option("--weights", *weights, "Stage-1 model (.safetensors)")->required();
  c->add_option("--queries", *queries, "anchors: training queries.csv with poses")->required();
  c->add_option("--gallery", *gallery,
                "training database folder(s): the reference grid, then pose-near positives")
      ->required();
  c->add_option("--out", *out, "triplet file (.csv); a summary .json is written beside it")
      ->required();
  c->add_option("--top-m", o->top_m, "Top-M neighbours per anchor")->capture_default_str();
  c->add_option("--tau-d", o->tau_d, "negatives are farther than this (m)")->capture_default_str();
  c->add_option("--tau-s", o->tau_s, "negatives are more similar than this (cosine)")
      ->capture_default_str();
  c->add_option("--size", *size, "input side (multiple of 14)")->capture_default_str();
  auto allow_empty = std::make_shared<bool>(false);
  c->add_flag("--allow-empty", *allow_empty,
              "no triplet is not an error (an empty triplet file is written)");
  c->callback([=, &global] {
    RIM_CHECK(*size >= 14 && *size % 14 == 0)
        << "rim mine: --size must be a positive multiple of 14, got " << *size;
    const c10::Device device = ParseDevice(global.device);
    nets::VprModel model = train::LoadModel(*weights);
    model->to(device);
    Gallery a = QueryImages(*queries), g = DbImages(*gallery);
    std::vector<std::string> read = {*weights, *queries};
    std::vector<std::string> trees;
    for (const auto& d : *gallery) {
      const auto r = DatabaseInputs(d, &trees);
      read.insert(read.end(), r.begin(), r.end());
    }
    const std::vector<std::string> written = {*out,
                                              fs::path(*out).replace_extension(".json").string()};
    CheckOutputsAgainstInputs("rim mine", read, written, trees);
    CheckOutputsAreNotDatabaseFiles("rim mine", written);
    const OutputLock lock = OutputLock::File(*out, "rim mine");  // the triplets and their summary
    train::TokenCache cache(model->backbone(), *size, *size, device);
    at::Tensor va = train::EncodeImages(model, a.images, *size, *size, 8, &cache, !global.quiet);
    at::Tensor vg = train::EncodeImages(model, g.images, *size, *size, 8, &cache, !global.quiet);
    ProgressBar bar("mining", int64_t(a.images.size()), !global.quiet);
    auto report =
        mining::MineHardNegatives(va, a.positions, vg, g.positions, *o,
                                  [&](int64_t done, int64_t) { bar.Update(done - bar.count()); });
    bar.Finish();
    RIM_CHECK(!report.triplets.empty() || *allow_empty)
        << "rim mine: no triplet: none of the " << report.anchors
        << " anchors has a view more similar than --tau-s " << o->tau_s << " farther than --tau-d "
        << o->tau_d << " m (" << report.anchors_without_positive
        << " without a co-located positive); nothing written to '" << *out
        << "' (--allow-empty writes the empty file; Stage 2 needs triplets)";
    if (fs::path(*out).has_parent_path()) fs::create_directories(fs::path(*out).parent_path());
    mining::WriteTripletsCsv(*out, report, a.images, g.images);
    nlohmann::json summary = {{"anchors", report.anchors},
                              {"anchors_with_negatives", report.anchors_with_negatives},
                              {"anchors_without_positive", report.anchors_without_positive},
                              {"triplets", report.triplets.size()},
                              {"top_m", o->top_m},
                              {"tau_d", o->tau_d},
                              {"tau_s", o->tau_s},
                              {"seconds", report.seconds}};
    // The distributions that choose tau_d, tau_s and M (issue 16): how far and how similar the
    // mined negatives are, against the positives they are paired with, and triplets per anchor.
    std::map<std::string, std::vector<double>> dists;
    std::map<int64_t, double> per_anchor;
    for (const mining::Triplet& t : report.triplets) {
      dists["negative_distance_m"].push_back(t.dist_negative);
      dists["negative_cosine"].push_back(t.cos_negative);
      dists["positive_distance_m"].push_back(t.dist_positive);
      dists["positive_cosine"].push_back(t.cos_positive);
      per_anchor[t.anchor] += 1;
    }
    for (const auto& [anchor_index, n] : per_anchor) dists["triplets_per_anchor"].push_back(n);
    nlohmann::json quantiles = nlohmann::json::object();
    for (auto& [name, v] : dists) {
      std::sort(v.begin(), v.end());
      auto q = [&v](double f) { return v[size_t(std::lround(f * double(v.size() - 1)))]; };
      quantiles[name] = {{"min", v.front()},
                         {"p10", q(0.1)},
                         {"median", q(0.5)},
                         {"p90", q(0.9)},
                         {"max", v.back()}};
    }
    summary["quantiles"] = quantiles;
    WriteFileAtomic(fs::path(*out).replace_extension(".json").string(), summary.dump(2) + "\n");
    std::cout << "mined " << report.triplets.size()
              << " triplets: " << report.anchors_with_negatives << " of " << report.anchors
              << " anchors have a visually similar view farther than " << o->tau_d << " m ("
              << report.anchors_without_positive << " without a co-located positive) -> " << *out
              << "\n";
    for (const auto& [name, q] : quantiles.items()) {
      std::cout << "  " << name << ": min " << q["min"].get<double>() << ", p10 "
                << q["p10"].get<double>() << ", median " << q["median"].get<double>() << ", p90 "
                << q["p90"].get<double>() << ", max " << q["max"].get<double>() << "\n";
    }
  });
}

}  // namespace

void AddMiningCommands(CLI::App& app, const GlobalOptions& global) {
  AddMineCommand(app, global);
  RequireFiniteFloats(app);  // no inf or NaN in any float option (data/core/cli_checks.h)
}

}  // namespace rim
