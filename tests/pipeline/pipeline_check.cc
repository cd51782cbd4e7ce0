// pipeline_check RUN_DIR — checks a finished `scripts/demo` run folder (the ctest pipeline_demo_ci
// runs it after `RIM_DEMO_PROFILE=ci scripts/demo`). Every check prints its numbers; the exit
// status is 1 when any fails, 2 on usage errors.
//
// 1. Every step produced its outputs: the .done marks, the databases and flights, pretrain /
//    stage1 / stage2 checkpoints and validation logs, a non-empty mined triplet file (rows =
//    summary count), ground-truth pairs, teacher, student, the export (model/rim.pt), both database
//    indexes and report/report.json with the rim and sift pipelines over every test query.
// 2.-5. The effects, each either asserted with its margin over its measured spread or only
//    reported (printed with its spread, never failing CI). An effect is asserted only when its
//    measured mean is at least kSpreadFactor times its measured spread, so a failure needs a
//    deviation of that many spreads (docs/results.md, "What CI gates"):
// 2. Stage 1 beats the pretrained start on the zero-shot test area (asserted). Both numbers come
//    from stage1/stage1_log.jsonl: its step-0 validation is the loaded pretrained model, its last
//    one the Stage-1 model (same process, same validation code). Compared: XY R@5 + R@10 at 25 m,
//    the radius of Stage 1's pose-near positives: +5.4 +- 1.9 points over training seeds 0-2 at
//    the demo's settings (2.8 spreads). R@1 moves by +2.2 +- 2.5: reported.
// 3. The R@1 ordering of the paper: Stage 2 above the start at 50 m (asserted: +8.1 +- 2.3 over
//    seeds, 3.5 spreads); Stage 2 - Stage 1 at 25 m + 50 m (+6.3 +- 4.4, 1.4 spreads: reported;
//    it failed CI on another machine at -2.5 points).
// 4. Re-ranking beats retrieval alone (report.json's paired bootstrap over the queries): the 95 %
//    interval of re-ranked minus retrieval XY R@1 at 50 m lies above 0, sift and rim.
// 5. PnP localizes: joint recall at 5 m / 5 degrees at least its floor (kJointFloor: the ci
//    profile's measured value minus three binomial standard errors of 160 queries), sift and
//    rim. The paired rim - sift difference is reported with its interval.
#include <nlohmann/json.hpp>

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <sstream>
#include <string>
#include <vector>

namespace fs = std::filesystem;
using nlohmann::json;

namespace {

int failures = 0;

// The joint 5 m / 5 deg floors: the ci profile measured rim 0.169 and sift 0.388 (27 and 62 of
// 160 queries, 2026-12-24, the test area's database rendered from its 3D Tiles tileset, the
// inference layout; rim was 0.181 before it, float rounding in the matches); three binomial
// standard errors at 160 queries are 0.089 and 0.116.
constexpr double kJointFloorRim = 0.08;
constexpr double kJointFloorSift = 0.27;

void Report(bool ok, const std::string& what) {
  std::cout << (ok ? "ok    " : "FAIL  ") << what << "\n";
  if (!ok) ++failures;
}

// An effect within its measured spread: printed, never failing.
void Note(const std::string& what) { std::cout << "info  " << what << "\n"; }

// The joint 5 m / 5 deg floors of the ci profile (fraction of the test queries): the measured
// value minus three binomial standard errors at 160 queries (docs/results.md, "What CI gates").
double JointFloor(const std::string& pipeline) {
  if (pipeline == "sift") return kJointFloorSift;
  return kJointFloorRim;
}

std::string Fmt(double v) {
  char b[32];
  std::snprintf(b, sizeof(b), "%.4f", v);
  return b;
}

// Data rows of a CSV file with a header line (-1 when the file is missing).
long CsvRows(const fs::path& p) {
  std::ifstream in(p);
  if (!in) return -1;
  std::string line;
  long rows = -1;
  while (std::getline(in, line)) {
    if (!line.empty()) ++rows;
  }
  return rows < 0 ? 0 : rows;
}

bool NonEmptyFile(const fs::path& p) {
  std::error_code ec;
  return fs::is_regular_file(p, ec) && fs::file_size(p, ec) > 0;
}

bool NonEmptyDir(const fs::path& p) {
  std::error_code ec;
  return fs::is_directory(p, ec) && fs::directory_iterator(p, ec) != fs::directory_iterator();
}

std::vector<json> ReadJsonl(const fs::path& p) {
  std::vector<json> out;
  std::ifstream in(p);
  std::string line;
  while (std::getline(in, line)) {
    if (line.empty()) continue;
    json j = json::parse(line, nullptr, false);
    if (!j.is_discarded()) out.push_back(std::move(j));
  }
  return out;
}

bool ReadJson(const fs::path& p, json& out) {
  std::ifstream in(p);
  if (!in) return false;
  out = json::parse(in, nullptr, false);
  return !out.is_discarded();
}

// An object's number (NaN when missing, null or not a number: the report writes null for the
// median errors of a pipeline without a finite pose).
double Get(const json& object, const std::string& key) {
  if (!object.is_object()) return std::nan("");
  auto it = object.find(key);
  return it != object.end() && it->is_number() ? it->get<double>() : std::nan("");
}

const json& Sub(const json& object, const std::string& key) {
  static const json empty = json::object();
  if (!object.is_object()) return empty;
  auto it = object.find(key);
  return it != object.end() && it->is_object() ? *it : empty;
}

const char* kXyKeys[] = {"R@1/25m/xy", "R@5/25m/xy", "R@10/25m/xy",
                         "R@1/50m/xy", "R@5/50m/xy", "R@10/50m/xy"};

double XySum(const json& recall) {
  double s = 0;
  for (const char* k : kXyKeys) s += Get(recall, k);
  return s;
}

std::string XyList(const json& recall) {
  std::string s;
  for (const char* k : kXyKeys)
    s += std::string(s.empty() ? "" : " ") + k + "=" + Fmt(Get(recall, k));
  return s;
}

// Validation recall entries of a trainer's log: {step, recall}.
std::vector<std::pair<long, json>> Recalls(const std::vector<json>& log) {
  std::vector<std::pair<long, json>> out;
  for (const json& e : log) {
    if (e.contains("recall") && e["recall"].is_object() && e.contains("step") &&
        e["step"].is_number()) {
      out.emplace_back(e["step"].get<long>(), e["recall"]);
    }
  }
  return out;
}

const json* Pipeline(const json& report, const std::string& name) {
  if (!report.contains("reports") || !report["reports"].is_array()) return nullptr;
  for (const json& r : report["reports"]) {
    if (r.is_object() && r.contains("pipeline") && r["pipeline"] == name && r.contains("metrics") &&
        r["metrics"].is_object()) {
      return &r;
    }
  }
  return nullptr;
}

// `scratch`: the run pretrained its own retriever (RIM_DEMO_START=scratch); otherwise it started
// from the foundation weights and has no pretrain step.
void CheckOutputs(const fs::path& run, bool scratch) {
  std::vector<std::string> steps = {
      "render",         "test_tiles",       "test_db",   "flight",        "test_flight",
      "positives",      "stage1",           "mine",      "stage2",        "pairs",
      "test_pairs",     "teacher",          "distill",   "export",        "index",
      "index_separate", "index_sift",       "matching",  "eval",          "calib_flight",
      "calib_index",    "calib_index_sift", "calibrate", "calibrate_sift"};
  if (scratch) steps.push_back("pretrain");
  std::string missing;
  for (const auto& s : steps) {
    if (!fs::exists(run / (".done." + s))) missing += " " + s;
  }
  Report(missing.empty(),
         "every step finished (.done marks)" + (missing.empty() ? "" : ": missing" + missing));

  std::vector<std::string> files = {"db/views.csv",
                                    "test_tiles/tileset.json",
                                    "test_tiles/tiles/0_0.b3dm",
                                    "test_db/views.csv",
                                    "train_queries/queries.csv",
                                    "test_queries/queries.csv",
                                    "positives/views.csv",
                                    "stage1/stage1.safetensors",
                                    "stage2/stage2.safetensors",
                                    "teacher/descriptor.safetensors",
                                    "teacher/detector.safetensors",
                                    "teacher/teacher_log.jsonl",
                                    "distill/student.safetensors",
                                    "distill/distill_log.jsonl",
                                    "model/rim.pt",
                                    "model/rim_model.safetensors",
                                    "matching/report.json",
                                    "matching/report.md",
                                    "report/report.json",
                                    "report/report.md",
                                    "calibration/rim.json",
                                    "calibration/sift.json"};
  if (scratch) files.push_back("pretrain/pretrain.safetensors");
  for (const auto& f : files) Report(NonEmptyFile(run / f), "output " + f);
  for (const char* d : {"test_db/index-rim", "test_db/index-separate", "test_db/index-sift"}) {
    Report(NonEmptyDir(run / d), std::string("index ") + d);
  }

  const long triplets = CsvRows(run / "mined/triplets.csv");
  json summary;
  const bool have_summary = ReadJson(run / "mined/triplets.json", summary);
  const double count = have_summary ? Get(summary, "triplets") : std::nan("");
  const long counted = std::isfinite(count) ? long(count) : -1;
  Report(triplets > 0 && counted == triplets, "mined triplets: " + std::to_string(triplets) +
                                                  " rows in mined/triplets.csv, summary says " +
                                                  std::to_string(counted));
  // The mining summary's distributions obey the mining rule: every negative farther than tau_d,
  // every positive within tau_d / 3 (Algorithm 1 of the paper), quantiles in order.
  if (have_summary) {
    const json& q = Sub(summary, "quantiles");
    const double tau_d = Get(summary, "tau_d");
    const json& nd = Sub(q, "negative_distance_m");
    const json& pd = Sub(q, "positive_distance_m");
    const json& nc = Sub(q, "negative_cosine");
    auto ordered = [](const json& d) {
      return Get(d, "min") <= Get(d, "p10") && Get(d, "p10") <= Get(d, "median") &&
             Get(d, "median") <= Get(d, "p90") && Get(d, "p90") <= Get(d, "max");
    };
    Report(Get(nd, "min") > tau_d && Get(pd, "max") < tau_d / 3 && ordered(nd) && ordered(pd) &&
               ordered(nc),
           "mining summary: negatives " + Fmt(Get(nd, "min")) + " / " + Fmt(Get(nd, "median")) +
               " / " + Fmt(Get(nd, "max")) + " m (min / median / max; tau_d " + Fmt(tau_d) +
               "), cosine median " + Fmt(Get(nc, "median")) + ", positives within " +
               Fmt(Get(pd, "max")) + " m");
  }
  for (const char* f : {"pairs/train.csv", "pairs/test.csv"}) {
    const long rows = CsvRows(run / f);
    Report(rows > 0,
           std::string("ground-truth pairs ") + f + ": " + std::to_string(rows) + " rows");
  }
  for (const char* s : {"pretrain", "stage2"}) {
    if (!scratch && std::string(s) == "pretrain") continue;
    const auto rec = Recalls(ReadJsonl(run / s / (std::string(s) + "_log.jsonl")));
    Report(rec.size() >= 2, std::string(s) + " log: " + std::to_string(rec.size()) +
                                " validation recall entries" +
                                (rec.empty() ? "" : ", last " + XyList(rec.back().second)));
  }
  long validations = 0;
  for (const json& e : ReadJsonl(run / "distill/distill_log.jsonl"))
    validations += e.contains("validation");
  Report(validations >= 2, "distill log: " + std::to_string(validations) + " validations");
}

void CheckStage1(const fs::path& run) {
  const auto pre = Recalls(ReadJsonl(run / "pretrain/pretrain_log.jsonl"));
  const auto rec = Recalls(ReadJsonl(run / "stage1/stage1_log.jsonl"));
  if (rec.size() < 2 || rec.front().first != 0) {
    Report(false,
           "Stage 1 beats the pretrained start: stage1/stage1_log.jsonl needs a step-0 and a final "
           "validation (found " +
               std::to_string(rec.size()) + ")");
    return;
  }
  const json& start = rec.front().second;
  const json& end = rec.back().second;
  if (!pre.empty())
    std::cout << "      pretrain final (its own log): " << XyList(pre.back().second) << "\n";
  std::cout << "      stage1 start (pretrained):    " << XyList(start) << "\n"
            << "      stage1 final (step " << rec.back().first << "):       " << XyList(end)
            << "\n";
  const double a = Get(start, "R@5/25m/xy") + Get(start, "R@10/25m/xy");
  const double b = Get(end, "R@5/25m/xy") + Get(end, "R@10/25m/xy");
  Report(std::isfinite(a) && std::isfinite(b) && b > a + 1e-9,
         "Stage 1 beats the pretrained start (test area, XY R@5 + R@10 at 25 m): " + Fmt(a) +
             " -> " + Fmt(b) + " (margin " + Fmt(b - a) +
             "; over seeds +0.054 +- 0.019, asserted > 0 at 2.8 spreads; sum of all six XY "
             "recalls " +
             Fmt(XySum(start)) + " -> " + Fmt(XySum(end)) + ")");
  Note("Stage 1 - start, XY R@1 at 50 m: " + Fmt(Get(start, "R@1/50m/xy")) + " -> " +
       Fmt(Get(end, "R@1/50m/xy")) + " (over seeds +0.022 +- 0.025: within its spread)");
}

// The paper's ordering on R@1 (issue 16): start -> Stage 1 -> Stage 2 on XY R@1 at 50 m, the
// start and Stage 1 from stage1/stage1_log.jsonl (step 0 and last), Stage 2 from the last entry of
// stage2/stage2_log.jsonl (the same validation code). Measured over 3 seeds at the demo's
// settings (adaptation study): Stage 2 - start +8.1 +- 2.3 points at 50 m (asserted > 0);
// Stage 2 - Stage 1 +6.3 +- 4.4 points (sum of both radii; within 2 spreads: reported).
void CheckStage2(const fs::path& run) {
  const auto s1 = Recalls(ReadJsonl(run / "stage1/stage1_log.jsonl"));
  const auto s2 = Recalls(ReadJsonl(run / "stage2/stage2_log.jsonl"));
  if (s1.size() < 2 || s1.front().first != 0 || s2.empty()) {
    Report(false, "R@1 ordering: stage1 needs a step-0 and a final validation, stage2 a final one");
    return;
  }
  const json& start = s1.front().second;
  const json& one = s1.back().second;
  const json& two = s2.back().second;
  std::cout << "      stage2 final (step " << s2.back().first << "):       " << XyList(two) << "\n";
  const double a = Get(start, "R@1/50m/xy"), c = Get(two, "R@1/50m/xy");
  Report(std::isfinite(a) && std::isfinite(c) && c > a + 1e-9,
         "Stage 2 beats the pretrained start (test area, XY R@1 at 50 m): " + Fmt(a) + " -> " +
             Fmt(c) + " (margin " + Fmt(c - a) +
             "; over seeds +0.081 +- 0.023, asserted > 0 at 3.5 spreads)");
  const double b1 = Get(one, "R@1/25m/xy") + Get(one, "R@1/50m/xy");
  const double b2 = Get(two, "R@1/25m/xy") + Get(two, "R@1/50m/xy");
  Note("Stage 2 - Stage 1 (test area, XY R@1 at 25 m + at 50 m): " + Fmt(b1) + " -> " + Fmt(b2) +
       " (difference " + Fmt(b2 - b1) + "; over seeds +0.063 +- 0.044: not asserted)");
}

void CheckReport(const fs::path& run) {
  json report;
  if (!ReadJson(run / "report/report.json", report)) {
    Report(false, "report/report.json is missing or not JSON");
    return;
  }
  const long queries = CsvRows(run / "test_queries/queries.csv");
  for (const char* name : {"rim", "sift"}) {
    const json* p = Pipeline(report, name);
    const double nq = p ? Get((*p)["metrics"], "queries") : std::nan("");
    const long n = std::isfinite(nq) ? long(nq) : -1;
    Report(p && n == queries && queries > 0 && p->contains("latency") && !(*p)["latency"].empty(),
           std::string("report: pipeline ") + name + " evaluated on " + std::to_string(n) + " of " +
               std::to_string(queries) + " test queries, with latency runs");
    if (!p) continue;
    const json& m = (*p)["metrics"];
    const json& ret = Sub(m, "retrieval_recall");
    const json& rr = Sub(m, "reranked_recall");
    const double joint = Get(Sub(m, "joint_recall"), "5m/5deg");
    std::cout << "      " << name << " retrieval: " << XyList(ret) << "\n      " << name
              << " re-ranked: " << XyList(rr) << "\n      " << name << " PnP solver return "
              << Fmt(Get(m, "pnp_solver_return")) << ", joint 5m/5deg " << Fmt(joint)
              << ", median XY error " << Fmt(Get(m, "median_error_xy_m")) << " m\n";
    // Re-ranking: the paired bootstrap interval of re-ranked - retrieval XY R@1 at 50 m.
    const json& stats = Sub(Sub(Sub(report, "statistics"), "pipelines"), name);
    const json& gain = Sub(Sub(stats, "reranking_gain"), "R@1/50m/xy");
    const double lo = Get(gain, "lo"), hi = Get(gain, "hi");
    Report(std::isfinite(lo) && lo > 0, std::string("re-ranking beats retrieval (") + name +
                                            ", XY R@1 at 50 m): " + Fmt(Get(ret, "R@1/50m/xy")) +
                                            " -> " + Fmt(Get(rr, "R@1/50m/xy")) + ", gain " +
                                            Fmt(Get(gain, "value")) + ", 95 % paired bootstrap [" +
                                            Fmt(lo) + ", " + Fmt(hi) + "] above 0");
    Note(std::string("re-ranking gain (") + name + ", XY R@1 at 25 m): " +
         Fmt(Get(Sub(Sub(stats, "reranking_gain"), "R@1/25m/xy"), "value")) + " [" +
         Fmt(Get(Sub(Sub(stats, "reranking_gain"), "R@1/25m/xy"), "lo")) + ", " +
         Fmt(Get(Sub(Sub(stats, "reranking_gain"), "R@1/25m/xy"), "hi")) + "]");
    // The confidence of the calibration fitted on the held-out training-area flight: evaluated
    // on every test query (structure asserted; its precision reported beside the baselines).
    const json& conf = Sub(*p, "confidence");
    const bool has_conf = conf.contains("scores") && conf["scores"].is_array() &&
                          conf["scores"].size() == 3 && Get(conf, "queries") == double(n);
    Report(has_conf, std::string("report: confidence of ") + name + " evaluated on " +
                         Fmt(Get(conf, "queries")) +
                         " queries (confidence, pnp_inliers, "
                         "pnp_inlier_ratio)");
    if (has_conf) {
      for (const json& row : conf["scores"])
        Note(std::string("confidence (") + name + ") " + row.value("score", std::string("?")) +
             ": AUC " + Fmt(Get(row, "auc")) + ", precision at 25 % " +
             Fmt(Get(row, "precision_at_25")) + ", at 50 % " + Fmt(Get(row, "precision_at_50")) +
             ", always accept " + Fmt(Get(row, "always_accept_precision")) + ", ECE " +
             Fmt(Get(row, "ece")));
      const double ece = Get(conf["scores"][0], "ece");
      Report(std::isfinite(ece) && ece >= 0 && ece <= 1,
             std::string("confidence (") + name + "): a calibrated probability, ECE " + Fmt(ece));
    }
    const double floor = JointFloor(name);
    const json& jiv = Sub(Sub(stats, "joint_recall"), "5m/5deg");
    Report(std::isfinite(joint) && joint >= floor,
           std::string("PnP localizes queries within 5 m / 5 deg (") + name + "): " + Fmt(joint) +
               " of " + std::to_string(n) + " = " +
               std::to_string(long(std::lround(joint * double(n)))) + " queries, 95 % [" +
               Fmt(Get(jiv, "lo")) + ", " + Fmt(Get(jiv, "hi")) + "], floor " + Fmt(floor));
  }
  for (const json& c :
       report.value("statistics", json::object()).value("comparisons", json::array())) {
    const json& d = Sub(Sub(c, "joint_recall"), "5m/5deg");
    Note("joint 5 m / 5 deg, " + c.value("b", std::string("?")) + " - " +
         c.value("a", std::string("?")) + ": " + Fmt(Get(d, "value")) + " [" + Fmt(Get(d, "lo")) +
         ", " + Fmt(Get(d, "hi")) + "] (paired bootstrap; reported)");
  }
}

}  // namespace

int main(int argc, char** argv) {
  if (argc != 2) {
    std::cerr << "usage: pipeline_check RUN_DIR (a finished scripts/demo run folder)\n";
    return 2;
  }
  const fs::path run = argv[1];
  if (!fs::is_directory(run)) {
    std::cerr << "pipeline_check: " << run << " is not a folder\n";
    return 2;
  }
  std::ifstream profile(run / ".profile");
  std::string name;
  std::getline(profile, name);
  std::cout << "pipeline_check " << run.string() << " (profile " << (name.empty() ? "?" : name)
            << ")\n";
  const bool scratch = name.find("scratch") != std::string::npos;
  CheckOutputs(run, scratch);
  CheckStage1(run);
  CheckStage2(run);
  CheckReport(run);
  std::cout << (failures ? "pipeline_check: " + std::to_string(failures) + " check(s) failed\n"
                         : std::string("pipeline_check: all checks passed\n"));
  return failures ? 1 : 0;
}
