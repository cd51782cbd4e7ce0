#include "infer/localize/matching_commands.h"

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>
#include <spdlog/spdlog.h>

#include <cstdio>
#include <memory>
#include <sstream>

#include "data/core/check.h"
#include "data/core/lock.h"
#include "data/core/paths.h"
#include "infer/localize/backend_cli.h"
#include "infer/localize/matching_eval.h"

namespace rim {
namespace {

struct MatchingCli {
  std::string pairs, report, compare = "sift,separate,rim";
  localize::BackendArgs backend;  // the backend group's flags that matching uses
  localize::MatchingEvalOptions eval;
  int64_t limit = 0;
};

}  // namespace

void AddMatchingEvalCommands(CLI::App& app, const GlobalOptions& global) {
  auto o = std::make_shared<MatchingCli>();
  auto* c = app.add_subcommand(
      "eval-matching",
      "matching benchmark on ground-truth pairs (rim pairs): repeatability, correct matches and "
      "precision at "
      "1/3/5 px, USAC-MAGSAC inliers, relative-pose AUC at 5/10/20 deg, per local-feature backend");
  c->add_option("--pairs", o->pairs,
                "pairs file of rim pairs (exact correspondences through the coordinate maps)")
      ->required();
  c->add_option("--report", o->report,
                "output folder: report.json, report.md, precision.png, matches_<backend>.png")
      ->required();
  c->add_option("--compare", o->compare, "backends side by side: sift, separate, rim")
      ->capture_default_str();
  c->add_option("--limit", o->limit, "first N pairs only (0: all)")->check(CLI::NonNegativeNumber);
  // The retriever is the global branch of sift/separate, unused by the metrics.
  localize::AddBackendOptions(
      c, o->backend,
      {"--retriever", "--detector", "--descriptor", "--dinov2", "--rim-model", "--size",
       "--keypoints", "--sift-max-side", "--match-threshold", "--refine-px"});
  c->add_option("--ransac-px", o->eval.ransac_px,
                "USAC-MAGSAC threshold (px), as localization's re-ranking")
      ->capture_default_str();
  c->add_option("--threshold-side", o->eval.threshold_side,
                "--ransac-px is in pixels of the image resized to this longer side, as "
                "localization's (0: image pixels)")
      ->capture_default_str();
  c->add_option("--pose-px", o->eval.pose_px,
                "essential-matrix RANSAC threshold (px; MegaDepth-1500: 0.5)")
      ->capture_default_str();
  c->callback([c, o, &global] {
    using localize::LocalMethod;
    const std::vector<LocalMethod> kinds =
        localize::ParseLocalMethods(o->compare, "rim eval-matching: --compare");
    localize::CheckBackendFlags(c, kinds, "eval-matching");
    localize::CheckBackendNumbers(o->backend.backend, "eval-matching");
    localize::FinalizeBackend(o->backend, global);
    const localize::BackendOptions& opts = o->backend.backend;
    o->eval.progress = !global.quiet;
    const std::vector<std::string> written = {o->report + "/report.json", o->report + "/report.md"};
    CheckOutputsAgainstInputs(
        "rim eval-matching",
        {o->pairs, opts.retriever, opts.detector, opts.descriptor, opts.dinov2, opts.rim_model},
        {o->report, written[0], written[1]});
    CheckOutputsAreNotDatabaseFiles("rim eval-matching", written);
    // Self-pairs, duplicated rows and swapped columns are refused by the reader (data/db/pairs.h).
    std::vector<PairRow> pairs = ReadPairsCsv(o->pairs);
    RIM_CHECK(!pairs.empty()) << o->pairs << ": no pairs";
    const OutputLock lock = OutputLock::Folder(o->report, "rim eval-matching");
    if (o->limit > 0 && size_t(o->limit) < pairs.size()) pairs.resize(size_t(o->limit));
    std::vector<localize::MatchingMetrics> metrics;
    std::vector<localize::PairMatches> examples;
    for (const LocalMethod k : kinds) {
      localize::BackendOptions bo = opts;
      bo.kind = k;
      if (k == LocalMethod::kSeparate && bo.retriever.empty())
        bo.retriever_model = "tiny";  // global branch unused here
      auto backend = localize::MakeBackend(bo);
      if (k == LocalMethod::kRim && (c->count("--size") || c->count("--keypoints"))) {
        // An exported archive fixes its input and keypoints: a --size / --keypoints it does not
        // have is refused, not replaced with an info line (the backends would be compared at
        // different sizes).
        const nlohmann::json id = nlohmann::json::parse(backend->Identity().config);
        const int w = id.at("input").at(0), h = id.at("input").at(1);
        const int64_t kp = id.at("num_keypoints");
        RIM_CHECK(c->count("--size") == 0 || (w == opts.width && h == opts.height))
            << "rim eval-matching: --rim-model " << opts.rim_model << " fixes the input at " << w
            << "x" << h << ", not --size " << opts.height
            << " (export it at that size, or leave --size out)";
        RIM_CHECK(c->count("--keypoints") == 0 || kp == opts.num_keypoints)
            << "rim eval-matching: --rim-model " << opts.rim_model << " fixes " << kp
            << " keypoints, not --keypoints " << opts.num_keypoints
            << " (export it with that many, or leave --keypoints out)";
      }
      examples.emplace_back();
      metrics.push_back(localize::EvaluateMatching(*backend, localize::LocalMethodName(k), pairs,
                                                   o->eval, &examples.back()));
    }
    localize::WriteMatchingReport(metrics, examples, o->eval, o->report);
    std::printf("%s", localize::MatchingMarkdown(metrics, o->eval).c_str());
    spdlog::info("matching report -> {}/report.md", o->report);
  });
}

}  // namespace rim
