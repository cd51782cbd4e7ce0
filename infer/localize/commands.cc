#include "infer/localize/commands.h"

#include <CLI/CLI.hpp>

#include <algorithm>
#include <cmath>
#include <chrono>
#include <spdlog/spdlog.h>

#include <cstdio>
#include <memory>
#include <filesystem>
#include <map>
#include <optional>
#include <sstream>
#include <vector>

#include "data/core/check.h"
#include "data/core/lock.h"
#include "data/core/paths.h"
#include "infer/core/cli.h"
#include "infer/core/device.h"
#include "data/core/fs.h"
#include "infer/localize/backend_cli.h"
#include "infer/localize/build_index.h"
#include "infer/localize/confidence.h"
#include "infer/localize/run.h"
#include "infer/retrieval/ann.h"

namespace rim {
namespace {

using Shared = localize::BackendArgs;  // the backend group (infer/localize/backend_cli.h)
using localize::AddBackendOptions;
using localize::CheckBackendFlags;
using localize::CheckBackendNumbers;

void Finalize(Shared& s, const GlobalOptions& g) { localize::FinalizeBackend(s, g); }

bool Given(const CLI::App* c, const char* flag) { return c->count(flag) > 0; }

struct LocalizeCli {
  Shared shared;
  localize::LocalizeOptions loc;
  localize::RunOptions run;
  std::string report;
  bool ann = false;
};

void AddLocalizeOptions(CLI::App* c, LocalizeCli& o) {
  AddBackendOptions(c, o.shared);
  c->add_option("--queries", o.run.queries_dir, "query folder with queries.csv")->required();
  c->add_option("--k", o.loc.top_k, "candidates retrieved and re-ranked (Top-K)")
      ->capture_default_str();
  c->add_option("--limit", o.run.limit, "first N queries only");
  c->add_option("--min-inliers", o.loc.min_verified_inliers,
                "gate: a Top-1 with fewer fundamental inliers gets no pose (0: no gate, always "
                "solve, as the paper)")
      ->capture_default_str();
  c->add_option("--verify-px", o.loc.fundamental.threshold_px,
                "USAC-MAGSAC fundamental inlier threshold, pixels at --threshold-side (the paper's "
                "8 at 322 px)")
      ->capture_default_str();
  c->add_option("--pnp-px", o.loc.pnp.reprojection_px,
                "RANSAC-PnP inlier threshold, pixels at --threshold-side")
      ->capture_default_str();
  c->add_flag("--verify-index", o.loc.verify_index,
              "hash every reference image again (each is hashed once per process and compared "
              "with the index's hash; this also re-hashes images hashed earlier in the process)");
  c->add_option(
       "--threshold-side", o.loc.threshold_side,
       "the thresholds are pixels of the query resized to this longer side and scale to each query "
       "(the paper's 322: 8 px is 5.57 px on a 224 x 168 query); 0: pixels of the query as given")
      ->capture_default_str();
  c->add_option("--occlusion", o.loc.occlusion_fraction,
                "central occlusion: fraction of the image area")
      ->capture_default_str();
  c->add_option("--rgb-noise", o.loc.rgb_noise_sigma, "Gaussian RGB noise sigma (8-bit units)")
      ->capture_default_str();
  c->add_option("--coord-noise", o.loc.coord_noise_px,
                "Gaussian noise of the query 2D coordinates at PnP (px)")
      ->capture_default_str();
  c->add_option("--wrong-pairs", o.loc.wrong_pair_fraction,
                "fraction of 2D-3D pairs deliberately permuted")
      ->capture_default_str();
  c->add_option("--perturb-seed", o.loc.seed, "seed of the perturbations")->capture_default_str();
  c->add_flag("--ann", o.ann, "approximate Top-K through the index's HNSW graph (rim index --ann)");
  c->add_option("--ann-ef", o.loc.ann_ef_search, "HNSW search list (recall vs speed)")
      ->capture_default_str();
}

// Numbers a run would otherwise take silently (issue 17: --limit -1 ran every query).
void CheckRunOptions(const LocalizeCli& o, const char* command) {
  RIM_CHECK(o.run.limit >= 0) << "rim " << command
                              << ": --limit must be 0 (all queries) or more, got " << o.run.limit;
  RIM_CHECK(o.loc.top_k >= 1) << "rim " << command << ": --k must be at least 1, got "
                              << o.loc.top_k;
  CheckBackendNumbers(o.shared.backend, command);
}

struct Session {
  std::unique_ptr<localize::FeatureBackend> backend;
  ReferenceDb db;
  std::unique_ptr<retrieval::DatabaseIndex> index;
};

// The database and the index of a session whose backend is made.
void OpenData(Session& ses, const Shared& s) {
  ses.db = ReferenceDb::Open(s.db, /*require_coordinates=*/false);
  ses.index = std::make_unique<retrieval::DatabaseIndex>(
      retrieval::DatabaseIndex::Open(s.index, ses.backend->Identity()));
}

Session Open(const Shared& s) {
  Session ses;
  ses.backend = localize::MakeBackend(s.backend);
  OpenData(ses, s);
  return ses;
}

// Whether the backend's model is an exported archive, which may carry a calibration.
bool MayCarryCalibration(const localize::BackendOptions& b) {
  const std::string& m = b.rim_model;
  return b.kind == localize::LocalMethod::kRim && m.size() > 3 &&
         m.compare(m.size() - 3, 3, ".pt") == 0;
}

std::vector<int> ParseInts(const std::string& list, const char* flag) {
  std::vector<int> v;
  std::stringstream ss(list);
  std::string item;
  while (std::getline(ss, item, ',')) {
    size_t used = 0;
    int x = 0;
    try {
      x = std::stoi(item, &used);
    } catch (const std::exception&) {
      used = 0;
    }
    RIM_CHECK(!item.empty() && used == item.size() && x > 0)
        << flag << ": '" << list << "' is not a comma-separated list of positive integers";
    v.push_back(x);
  }
  RIM_CHECK(!v.empty()) << flag << ": no value";
  return v;
}

void AddIndexCommand(CLI::App& app, const GlobalOptions& global) {
  auto s = std::make_shared<Shared>();
  auto io = std::make_shared<localize::IndexOptions>();
  auto* c = app.add_subcommand(
      "index", "cache every reference view's global descriptor, keypoints and local descriptors");
  AddBackendOptions(c, *s);
  c->add_option("--part-size", io->part_size, "views per part file (unit of resumption)")
      ->capture_default_str();
  c->add_flag("--half", io->half_descriptors, "store local descriptors as float16");
  c->add_flag("--overwrite", io->overwrite, "replace an index built by another model");
  auto ann = std::make_shared<bool>(false);
  auto ann_opts = std::make_shared<retrieval::AnnOptions>();
  c->add_flag("--ann", *ann,
              "also build the approximate HNSW graph (FAISS) over the global descriptors");
  c->add_option("--ann-m", ann_opts->hnsw_m, "HNSW degree")->capture_default_str();
  c->add_option("--ann-ef-construction", ann_opts->ef_construction, "HNSW build list")
      ->capture_default_str();
  c->callback([c, s, io, ann, ann_opts, &global] {
    CheckBackendFlags(c, {s->backend.kind}, "index");
    RIM_CHECK(!Given(c, "--refine-px"))
        << "rim index: --refine-px moves query points at localization (rim localize / eval); "
           "the index keeps the detector's keypoints";
    s->backend.refine_px = 0;  // reference views keep no dense map
    CheckBackendNumbers(s->backend, "index");
    Finalize(*s, global);
    io->out = s->index;
    io->progress = !global.quiet;
    const ReferenceDb db = ReferenceDb::Open(s->db);
    const OutputLock lock =
        OutputLock::Folder(io->out, "rim index");  // the parts and the HNSW graph
    auto backend = localize::MakeBackend(s->backend);
    const localize::IndexReport r = localize::BuildIndex(db, *backend, *io);
    spdlog::info("index {}: {} views ({} parts written, {} resumed), {} keypoints, {:.1f} s", r.dir,
                 r.views, r.parts_written, r.parts_resumed, r.keypoints, r.seconds);
    if (*ann) {
      const auto t0 = std::chrono::steady_clock::now();
      const retrieval::DatabaseIndex index =
          retrieval::DatabaseIndex::Open(r.dir, backend->Identity());
      retrieval::AnnIndex::Build(index.global(), *ann_opts).Save(retrieval::AnnPath(r.dir));
      spdlog::info("index {}: HNSW graph over {} descriptors in {:.1f} s -> {}", r.dir,
                   index.size(),
                   std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count(),
                   retrieval::AnnPath(r.dir));
    }
  });
}

// The localize options of a calibration run, recorded in the calibration file (a later run with
// other values is warned about: the confidence was fitted on that pipeline's statistics).
std::map<std::string, double> PipelineOf(const LocalizeCli& o) {
  return {{"top_k", o.loc.top_k},
          {"min_verified_inliers", o.loc.min_verified_inliers},
          {"verify_px", o.loc.fundamental.threshold_px},
          {"pnp_px", o.loc.pnp.reprojection_px},
          {"threshold_side", o.loc.threshold_side},
          {"size", o.shared.backend.height},
          {"keypoints", o.shared.backend.num_keypoints},
          {"match_threshold", o.shared.backend.dual_softmax.threshold},
          {"refine_px", o.shared.backend.refine_px}};
}

void CheckTarget(double m, double deg, const char* command) {
  RIM_CHECK(std::isfinite(m) && m > 0)
      << "rim " << command << ": --target-m must be positive metres, got " << m;
  RIM_CHECK(std::isfinite(deg) && deg > 0)
      << "rim " << command << ": --target-deg must be positive degrees, got " << deg;
}

struct ConfidenceCli {
  std::string calibration;
  double min_confidence = 0;
  double target_m = 5, target_deg = 5;
};

void AddLocalizeCommand(CLI::App& app, const GlobalOptions& global) {
  auto o = std::make_shared<LocalizeCli>();
  auto conf = std::make_shared<ConfidenceCli>();
  auto* c = app.add_subcommand(
      "localize", "6-DoF poses of a query set: retrieval, re-ranking, PnP (JSON lines)");
  AddLocalizeOptions(c, *o);
  c->add_option("--out", o->run.out, "results, one JSON line per query")->required();
  c->add_option("--report", o->report,
                "with ground truth: write the evaluation report into this folder");
  c->add_option("--calibration", conf->calibration,
                "confidence calibration of rim calibrate: every line gets \"confidence\", the "
                "probability that its pose is within the calibration's target error (default: "
                "the one a --rim-model archive carries, rim export --calibration)");
  c->add_option("--min-confidence", conf->min_confidence,
                "with a calibration: poses below this confidence (in [0, 1]) are written with "
                "\"accepted\": false (the pose is kept)");
  c->add_option("--target-m", conf->target_m,
                "with a calibration: the target error it must have been fitted for (metres)")
      ->capture_default_str();
  c->add_option("--target-deg", conf->target_deg,
                "with a calibration: the target error it must have been fitted for (degrees)")
      ->capture_default_str();
  c->callback([c, o, conf, &global] {
    CheckBackendFlags(c, {o->shared.backend.kind}, "localize");
    CheckRunOptions(*o, "localize");
    RIM_CHECK(o->ann || !Given(c, "--ann-ef")) << "rim localize: --ann-ef applies with --ann only";
    const bool calibrated = !conf->calibration.empty();
    // An exported archive may carry a calibration (rim export --calibration): known once loaded.
    const bool may_carry = MayCarryCalibration(o->shared.backend);
    RIM_CHECK(calibrated || may_carry || !Given(c, "--min-confidence"))
        << "rim localize: --min-confidence needs --calibration FILE (the confidence comes from a "
           "calibration fitted by rim calibrate) or an exported archive that carries one (rim "
           "export --calibration)";
    RIM_CHECK(calibrated || may_carry || (!Given(c, "--target-m") && !Given(c, "--target-deg")))
        << "rim localize: --target-m / --target-deg apply with --calibration only (or an "
           "exported archive that carries one)";
    RIM_CHECK(std::isfinite(conf->min_confidence) && conf->min_confidence >= 0 &&
              conf->min_confidence <= 1)
        << "rim localize: --min-confidence must be a probability in [0, 1], got "
        << conf->min_confidence;
    CheckTarget(conf->target_m, conf->target_deg, "localize");
    std::optional<localize::Calibration> calibration;
    const std::string kind = localize::LocalMethodName(o->shared.backend.kind);
    if (calibrated) {
      calibration = localize::Calibration::Load(conf->calibration);
      const std::string mismatch =
          localize::CalibrationMismatch(*calibration, kind, "", conf->target_m, conf->target_deg);
      RIM_CHECK(mismatch.empty()) << "rim localize: --calibration " << conf->calibration
                                  << " refused: " << mismatch;
    }
    {
      std::vector<std::string> inputs = DatabaseInputs(o->shared.db);
      const std::vector<std::string> q = DatabaseInputs(o->run.queries_dir);
      inputs.insert(inputs.end(), q.begin(), q.end());
      inputs.push_back(conf->calibration);
      std::vector<std::string> outputs = {o->run.out};
      if (!o->report.empty()) outputs.push_back(o->report);
      CheckOutputsAgainstInputs("rim localize", inputs, outputs);
      CheckOutputsAreNotDatabaseFiles("rim localize", {o->run.out});
    }
    Finalize(o->shared, global);
    if (o->ann) o->loc.ann_path = retrieval::AnnPath(o->shared.index);
    o->run.progress = !global.quiet;
    const auto queries = ReadQueriesCsv(o->run.queries_dir + "/queries.csv");
    if (!o->report.empty()) {
      for (const auto& q : queries)
        RIM_CHECK(q.ecef_from_cam)
            << "rim localize: --report needs ground truth, but query " << q.id << " has none";
    }
    Session ses;
    ses.backend = localize::MakeBackend(o->shared.backend);
    // The calibration: --calibration FILE, else the one an exported archive carries.
    std::string calibration_source = "--calibration " + conf->calibration;
    const std::string carried = ses.backend->CarriedCalibration();
    if (calibrated && !carried.empty()) {
      spdlog::info("rim localize: --calibration {} replaces the calibration carried by {}",
                   conf->calibration, o->shared.backend.rim_model);
    } else if (!calibrated && !carried.empty()) {
      calibration_source = "the calibration carried by " + o->shared.backend.rim_model;
      calibration = localize::Calibration::FromJson(carried, calibration_source);
      spdlog::info("rim localize: using {} ({} calibration queries, target {} m / {} deg)",
                   calibration_source, calibration->queries, calibration->target_m,
                   calibration->target_deg);
    } else if (!calibrated) {
      RIM_CHECK(!Given(c, "--min-confidence"))
          << "rim localize: --min-confidence needs --calibration FILE: "
          << o->shared.backend.rim_model
          << " carries no calibration (rim export --calibration FILE carries one)";
      RIM_CHECK(!Given(c, "--target-m") && !Given(c, "--target-deg"))
          << "rim localize: --target-m / --target-deg apply with --calibration only: "
          << o->shared.backend.rim_model << " carries no calibration";
    }
    if (calibration) {
      const std::string mismatch = localize::CalibrationMismatch(
          *calibration, kind, ses.backend->Identity().fingerprint, conf->target_m, conf->target_deg,
          ses.backend->ModelDescription());
      RIM_CHECK(mismatch.empty()) << "rim localize: " << calibration_source
                                  << " refused: " << mismatch;
      // Input size and keypoints are in the model description when both record it (an archive
      // fixes its own, whatever --size / --keypoints say).
      const bool described =
          !calibration->model.empty() && !ses.backend->ModelDescription().empty();
      for (const auto& [key, value] : PipelineOf(*o)) {
        if (described && (key == "size" || key == "keypoints")) continue;
        const auto it = calibration->pipeline.find(key);
        if (it != calibration->pipeline.end() && it->second != value)
          spdlog::warn(
              "rim localize: the calibration was fitted with {} = {}, this run uses {}: "
              "its confidence may be off",
              key, it->second, value);
      }
    }
    OpenData(ses, o->shared);
    localize::Localizer loc(*ses.backend, ses.db, *ses.index, o->loc);
    const OutputLock out_lock = OutputLock::File(o->run.out, "rim localize");
    const OutputLock report_lock =
        o->report.empty() ? OutputLock() : OutputLock::Folder(o->report, "rim localize");
    auto results = localize::RunQueries(loc, queries, o->run);
    if (calibration) {
      // The lines were written as the queries ran; the calibrated file replaces them at once.
      int accepted = 0;
      for (auto& r : results) {
        r.confidence =
            calibration->Probability(localize::ExtractConfidenceFeatures(r, ses.db.views()));
        if (Given(c, "--min-confidence")) {
          r.accepted = r.ok && *r.confidence >= conf->min_confidence;
          accepted += *r.accepted;
        }
      }
      WriteFileAtomic(o->run.out, [&](std::ostream& s) {
        for (const auto& r : results) s << localize::ToJsonLine(r) << "\n";
      });
      if (Given(c, "--min-confidence"))
        spdlog::info("accepted {} / {} poses at confidence >= {}", accepted, results.size(),
                     conf->min_confidence);
    }
    int ok = 0;
    std::vector<eval::PoseRecord> records;
    for (const auto& r : results) {
      ok += r.ok;
      if (r.ground_truth) records.push_back(localize::ToPoseRecord(r, ses.db));
    }
    spdlog::info("localized {} / {} queries -> {}", ok, results.size(), o->run.out);
    if (!records.empty() && records.size() == results.size()) {
      eval::EvalReport rep;
      rep.title = localize::LocalMethodName(o->shared.backend.kind);
      rep.top_k = o->loc.top_k;
      rep.min_verified_inliers = o->loc.min_verified_inliers;
      rep.verify_px = o->loc.fundamental.threshold_px;
      rep.pnp_px = o->loc.pnp.reprojection_px;
      rep.threshold_side = o->loc.threshold_side;
      if (o->shared.backend.kind != localize::LocalMethod::kSift)
        rep.match_threshold = o->shared.backend.dual_softmax.threshold;
      rep.metrics = eval::ComputeLocalizationMetrics(records, rep.recall);
      spdlog::info("PnP solver return {:.1f} %, joint 5 m/5 deg {:.1f} %, median 3D error {:.2f} m",
                   100 * rep.metrics.solver_return, 100 * rep.metrics.joint.at("5m/5deg"),
                   rep.metrics.median_3d_m);
      if (!o->report.empty()) {
        eval::WriteReport({rep}, o->report);
        spdlog::info("report -> {}/report.md", o->report);
      }
    }
  });
}

void AddCalibrateCommand(CLI::App& app, const GlobalOptions& global) {
  auto o = std::make_shared<LocalizeCli>();
  auto opt = std::make_shared<localize::CalibrationOptions>();
  auto out = std::make_shared<std::string>();
  auto* c = app.add_subcommand(
      "calibrate",
      "fit the per-pose confidence (logistic regression + isotonic calibration) on a flight with "
      "ground truth that is not the test flight");
  AddLocalizeOptions(c, *o);
  c->add_option("--out", *out, "the calibration file (JSON) rim localize --calibration reads")
      ->required();
  c->add_option("--results", o->run.out, "also write the per-query results (JSON lines)");
  c->add_option("--target-m", opt->target_m, "a pose is correct within this many metres (3D)")
      ->capture_default_str();
  c->add_option("--target-deg", opt->target_deg, "... and this many degrees of rotation")
      ->capture_default_str();
  c->add_option("--l2", opt->l2, "L2 penalty of the logistic regression (standardised features)")
      ->capture_default_str();
  c->callback([c, o, opt, out, &global] {
    CheckBackendFlags(c, {o->shared.backend.kind}, "calibrate");
    CheckRunOptions(*o, "calibrate");
    RIM_CHECK(o->ann || !Given(c, "--ann-ef")) << "rim calibrate: --ann-ef applies with --ann only";
    CheckTarget(opt->target_m, opt->target_deg, "calibrate");
    RIM_CHECK(std::isfinite(opt->l2) && opt->l2 >= 0)
        << "rim calibrate: --l2 must be >= 0, got " << opt->l2;
    {
      std::vector<std::string> inputs = DatabaseInputs(o->shared.db);
      const std::vector<std::string> q = DatabaseInputs(o->run.queries_dir);
      inputs.insert(inputs.end(), q.begin(), q.end());
      CheckOutputsAgainstInputs("rim calibrate", inputs, {*out, o->run.out});
      CheckOutputsAreNotDatabaseFiles("rim calibrate", {*out, o->run.out});
    }
    Finalize(o->shared, global);
    if (o->ann) o->loc.ann_path = retrieval::AnnPath(o->shared.index);
    o->run.progress = !global.quiet;
    const auto queries = ReadQueriesCsv(o->run.queries_dir + "/queries.csv");
    for (const auto& q : queries)
      RIM_CHECK(q.ecef_from_cam) << "rim calibrate: query " << q.id << " has no ground truth";
    const size_t n =
        o->run.limit > 0 ? std::min<size_t>(o->run.limit, queries.size()) : queries.size();
    RIM_CHECK(static_cast<int>(n) >= opt->min_queries)
        << "rim calibrate: calibration needs at least " << opt->min_queries
        << " queries with ground truth, got " << n;
    Session ses = Open(o->shared);
    localize::Localizer loc(*ses.backend, ses.db, *ses.index, o->loc);
    const OutputLock out_lock = OutputLock::File(*out, "rim calibrate");
    const OutputLock results_lock =
        o->run.out.empty() ? OutputLock() : OutputLock::File(o->run.out, "rim calibrate");
    const auto results = localize::RunQueries(loc, queries, o->run);
    std::vector<localize::ConfidenceFeatures> features;
    std::vector<int> correct;
    for (const auto& r : results) {
      features.push_back(localize::ExtractConfidenceFeatures(r, ses.db.views()));
      correct.push_back(localize::WithinTarget(r, opt->target_m, opt->target_deg));
    }
    localize::Calibration cal = localize::FitCalibration(features, correct, *opt);
    const retrieval::IndexIdentity id = ses.backend->Identity();
    cal.backend = id.backend;
    cal.fingerprint = id.fingerprint;
    cal.model = ses.backend->ModelDescription();
    cal.pipeline = PipelineOf(*o);
    cal.Save(*out);
    const std::vector<localize::ScoreEvaluation> rows =
        localize::EvaluateConfidence(results, ses.db.views(), &cal).rows;
    std::printf("calibration %s: %s, %d queries (%d posed), %.1f %% within %g m / %g deg\n",
                out->c_str(), cal.backend.c_str(), cal.queries, cal.posed, 100 * cal.positive_rate,
                cal.target_m, cal.target_deg);
    std::printf("in-sample ECE (10 equal-mass bins) %.4f, Brier %.4f\n\n", cal.in_sample_ece,
                cal.in_sample_brier);
    std::printf("| score | AUC precision-coverage | precision @25 %% | precision @50 %% |\n");
    std::printf("|---|---|---|---|\n");
    for (const auto& r : rows)
      std::printf("| %s | %.3f | %.3f | %.3f |\n", r.name.c_str(), r.curve.auc, r.curve.at_25,
                  r.curve.at_50);
    std::printf(
        "\nalways accept: precision %.3f (in-sample figures: judge the confidence on "
        "another flight)\n",
        rows.front().curve.base_rate);
  });
}

// "a,b=c" -> {"a", "b=c"} (empty items dropped).
std::vector<std::string> SplitCalibrationList(const std::string& list) {
  std::vector<std::string> out;
  std::stringstream in(list);
  std::string item;
  while (std::getline(in, item, ','))
    if (!item.empty()) out.push_back(item);
  return out;
}

// The report's view of a confidence evaluation.
eval::ConfidenceSummary ConfidenceSummaryOf(const localize::ConfidenceEvaluation& e) {
  eval::ConfidenceSummary out;
  out.target_m = e.target_m;
  out.target_deg = e.target_deg;
  out.queries = e.queries;
  for (const auto& r : e.rows) {
    eval::ConfidenceScoreRow row;
    row.score = r.name;
    row.auc = r.curve.auc;
    row.at_25 = r.curve.at_25;
    row.at_50 = r.curve.at_50;
    row.base_rate = r.curve.base_rate;
    row.ece = r.ece;
    row.brier = r.brier;
    row.coverage = r.curve.coverage;
    row.precision = r.curve.precision;
    out.rows.push_back(std::move(row));
  }
  for (const auto& b : e.reliability)
    out.reliability.push_back({b.count, b.mean_probability, b.fraction_correct});
  return out;
}

void AddEvalCommand(CLI::App& app, const GlobalOptions& global) {
  auto o = std::make_shared<LocalizeCli>();
  auto ks = std::make_shared<std::string>("5,10,20");
  auto warmup = std::make_shared<int>(3);
  auto lat_queries = std::make_shared<int>(100);
  auto backends = std::make_shared<std::string>();
  auto* c = app.add_subcommand(
      "eval", "paper metrics (recall before/after re-ranking, PnP, joint t/R) and latency per K");
  AddLocalizeOptions(c, *o);
  c->add_option("--report", o->report,
                "output folder: report.json, report.md, recall/latency/error_cdf PNGs")
      ->required();
  c->add_option(
      "--out", o->run.out,
      "also write the per-query results (JSON lines; <report>/<backend>.jsonl by default)");
  c->add_option("--latency-k", *ks, "K values of the latency runs")->capture_default_str();
  c->add_option("--warmup", *warmup, "untimed queries before each latency run (the paper: 3)")
      ->capture_default_str();
  c->add_option(
       "--latency-queries", *lat_queries,
       "timed queries per K, one at a time, spread evenly over the query set (the paper: 100)")
      ->capture_default_str();
  c->add_option("--compare", *backends,
                "several backends side by side, e.g. sift,separate (each with its default index)");
  auto calibrations = std::make_shared<std::string>();
  c->add_option("--calibration", *calibrations,
                "calibrations of rim calibrate to evaluate: FILE (one backend) or "
                "BACKEND=FILE,... (with --compare); the report gets each one's precision-coverage "
                "curve, ECE and Brier score beside the raw PnP inlier count and ratio");
  c->callback([c, o, ks, warmup, lat_queries, backends, calibrations, &global] {
    std::vector<localize::LocalMethod> kinds;
    if (backends->empty()) {
      kinds.push_back(o->shared.backend.kind);
    } else {
      RIM_CHECK(!Given(c, "--backend"))
          << "rim eval: --backend and --compare exclude each other (--compare "
          << "lists the backends)";
      kinds = localize::ParseLocalMethods(*backends, "rim eval: --compare");
    }
    CheckBackendFlags(c, kinds, "eval");
    CheckRunOptions(*o, "eval");
    RIM_CHECK(kinds.size() == 1 || !Given(c, "--index"))
        << "rim eval: --index names one index; with several --compare backends each uses "
           "<db>/index-<backend>";
    RIM_CHECK(kinds.size() == 1 || !Given(c, "--out"))
        << "rim eval: --out names one file; with several --compare backends the results go to "
        << "<report>/<backend>.jsonl";
    RIM_CHECK(o->ann || !Given(c, "--ann-ef")) << "rim eval: --ann-ef applies with --ann only";
    const std::vector<int> latency_ks = ParseInts(*ks, "--latency-k");
    // Calibrations per backend name; loaded (and checked against each backend) below.
    std::map<std::string, std::string> calibration_files;
    for (const std::string& item : SplitCalibrationList(*calibrations)) {
      const size_t eq = item.find('=');
      std::string name, file;
      if (eq == std::string::npos) {
        RIM_CHECK(kinds.size() == 1)
            << "rim eval: --calibration " << item << " names no backend; with several --compare "
            << "backends give BACKEND=FILE for each";
        name = localize::LocalMethodName(kinds.front());
        file = item;
      } else {
        name = item.substr(0, eq);
        file = item.substr(eq + 1);
      }
      bool known = false;
      for (auto k : kinds) known = known || localize::LocalMethodName(k) == name;
      RIM_CHECK(known) << "rim eval: --calibration names backend '" << name
                       << "', which this run does not evaluate";
      RIM_CHECK(!file.empty()) << "rim eval: --calibration " << item << " names no file";
      RIM_CHECK(calibration_files.emplace(name, file).second)
          << "rim eval: --calibration names backend " << name << " twice";
    }
    std::map<std::string, localize::Calibration> calibration_of;
    for (const auto& [name, file] : calibration_files) {
      localize::Calibration cal = localize::Calibration::Load(file);
      const std::string mismatch =
          localize::CalibrationMismatch(cal, name, "", cal.target_m, cal.target_deg);
      RIM_CHECK(mismatch.empty()) << "rim eval: --calibration " << file << " refused: " << mismatch;
      calibration_of.emplace(name, std::move(cal));
    }
    {
      std::vector<std::string> inputs = DatabaseInputs(o->shared.db);
      const std::vector<std::string> q = DatabaseInputs(o->run.queries_dir);
      inputs.insert(inputs.end(), q.begin(), q.end());
      for (const auto& [name, file] : calibration_files) inputs.push_back(file);
      CheckOutputsAgainstInputs("rim eval", inputs, {o->report, o->run.out});
      CheckOutputsAreNotDatabaseFiles("rim eval", {o->report + "/report.json", o->run.out});
    }
    o->shared.backend.kind = kinds.front();
    Finalize(o->shared, global);
    o->run.progress = !global.quiet;
    const auto queries = ReadQueriesCsv(o->run.queries_dir + "/queries.csv");
    for (const auto& q : queries)
      RIM_CHECK(q.ecef_from_cam) << "rim eval: query " << q.id << " has no ground truth";
    const OutputLock report_lock =
        OutputLock::Folder(o->report, "rim eval");  // its <backend>.jsonl too
    const OutputLock out_lock =
        o->run.out.empty() ? OutputLock() : OutputLock::File(o->run.out, "rim eval");
    std::vector<eval::EvalReport> reports;
    for (const localize::LocalMethod method : kinds) {
      const std::string kind = localize::LocalMethodName(method);
      Shared s = o->shared;
      s.backend.kind = method;
      if (kinds.size() > 1 || s.index.empty()) s.index = localize::DefaultIndexDir(s.db, kind);
      localize::LocalizeOptions lo = o->loc;
      if (o->ann) lo.ann_path = retrieval::AnnPath(s.index);
      Session ses = Open(s);
      // --calibration BACKEND=FILE, else the calibration an exported archive carries.
      std::optional<localize::Calibration> carried;
      const localize::Calibration* calibration = nullptr;
      std::string calibration_source;
      if (const auto it = calibration_of.find(kind); it != calibration_of.end()) {
        calibration = &it->second;
        calibration_source = "--calibration " + calibration_files.at(kind);
      } else if (const std::string text = ses.backend->CarriedCalibration(); !text.empty()) {
        calibration_source = "the calibration carried by " + s.backend.rim_model;
        carried = localize::Calibration::FromJson(text, calibration_source);
        calibration = &*carried;
        spdlog::info("rim eval: {}: evaluating {}", kind, calibration_source);
      }
      if (calibration) {
        const std::string mismatch = localize::CalibrationMismatch(
            *calibration, kind, ses.backend->Identity().fingerprint, calibration->target_m,
            calibration->target_deg, ses.backend->ModelDescription());
        RIM_CHECK(mismatch.empty())
            << "rim eval: " << calibration_source << " refused: " << mismatch;
      }
      localize::Localizer loc(*ses.backend, ses.db, *ses.index, lo);
      localize::RunOptions run = o->run;
      if (run.out.empty() || kinds.size() > 1) run.out = o->report + "/" + kind + ".jsonl";
      std::filesystem::create_directories(o->report);
      const auto results = localize::RunQueries(loc, queries, run);
      std::vector<eval::PoseRecord> records;
      for (const auto& r : results) records.push_back(localize::ToPoseRecord(r, ses.db));
      eval::EvalReport rep;
      rep.title = kind;
      rep.top_k = lo.top_k;
      rep.min_verified_inliers = lo.min_verified_inliers;
      rep.verify_px = lo.fundamental.threshold_px;
      rep.pnp_px = lo.pnp.reprojection_px;
      rep.threshold_side = lo.threshold_side;
      if (method != localize::LocalMethod::kSift)
        rep.match_threshold = s.backend.dual_softmax.threshold;
      rep.metrics = eval::ComputeLocalizationMetrics(records, rep.recall);
      if (calibration)
        rep.confidence = ConfidenceSummaryOf(localize::EvaluateConfidence(
            results, ses.db.views(), calibration, calibration->target_m, calibration->target_deg));
      rep.latency = localize::MeasureLatency(loc, queries, o->run.queries_dir, latency_ks, *warmup,
                                             *lat_queries, o->run.progress);
      reports.push_back(rep);
    }
    eval::WriteReport(reports, o->report);
    std::printf("%s", eval::ReportMarkdown(reports).c_str());
  });
}

}  // namespace

void AddLocalizeCommands(CLI::App& app, const GlobalOptions& global) {
  AddIndexCommand(app, global);
  AddLocalizeCommand(app, global);
  AddCalibrateCommand(app, global);
  AddEvalCommand(app, global);
}

}  // namespace rim
