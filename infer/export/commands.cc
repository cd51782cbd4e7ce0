#include "infer/export/commands.h"

#include <CLI/CLI.hpp>
#include <fmt/format.h>
#include <spdlog/spdlog.h>
#include <torch/torch.h>
#include <torch/version.h>

#include <algorithm>
#include <chrono>
#include <cstdint>
#include <filesystem>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "data/core/check.h"
#include "infer/core/memory.h"
#include "data/core/cli_checks.h"
#include "data/core/cli_options.h"
#include "data/core/lock.h"
#include "data/core/paths.h"
#include "infer/core/cli.h"
#include "infer/export/exported_rim.h"
#include "infer/localize/confidence.h"
#include "infer/localize/features.h"
#ifdef RIM_HAVE_ONNX
#include "infer/export/onnx_rim.h"
#endif

namespace rim {
namespace {

struct ExportCommand {
  std::string out;
  std::string model;  // one-file RimModel checkpoint
  nets::RimModelSources sources;
  std::string save_model;
  std::string calibration;                  // rim calibrate's file, carried in the export
  std::unique_ptr<ImageSizeOptions> sizes;  // --size, --height, --width of options
  bool no_dense = false;
  bool no_describe = false;
  bool check = true;
  std::string format = "torchscript";
  bool half = false;
  int time_runs = 0;
  deploy::ExportOptions options;
};

double MaxAbsDiff(const at::Tensor& a, const at::Tensor& b) {
  if (!a.defined() || !b.defined()) return 0;
  return (a - b).abs().max().item<double>();
}

void RunExport(ExportCommand& c, const GlobalOptions& global, const CLI::App& cmd) {
  c.sizes->Resolve("export");  // the sides' multiples: ExportOptions::Check
  if (c.model.empty() && cmd.count("--preset") == 0) {
    // Without the one-file model, a missing part would silently be random: ask for it.
    const std::pair<const char*, const std::string*> parts[] = {
        {"--retriever", &c.sources.retriever},
        {"--student", &c.sources.student},
        {"--detector", &c.sources.detector}};
    for (const auto& [flag, path] : parts) {
      RIM_CHECK(!path->empty())
          << "rim export: give --model, or all of --retriever, --student and --detector (no "
          << flag << "); --preset paper|tiny builds the missing parts with random weights "
          << "on purpose";
    }
  }
  RIM_CHECK(c.format == "torchscript" || c.format == "onnx")
      << "rim export: unknown --format '" << c.format << "' (torchscript or onnx)";
  // An .onnx name with the TorchScript writer wrote the archive, then failed and left it.
  RIM_CHECK(c.format == "onnx" || std::filesystem::path(c.out).extension() != ".onnx")
      << "rim export: --out '" << c.out
      << "' names an ONNX file but --format is torchscript; pass --format onnx, or name the "
         "archive .pt";
  RIM_CHECK(c.time_runs >= 0) << "rim export: --time-runs must be >= 0";
  RIM_CHECK(c.time_runs == 0 || c.format == "torchscript")
      << "rim export: --time-runs times the TorchScript archive in LibTorch; time an ONNX file "
         "in ONNX Runtime with `node scripts/onnx_run.js MODEL IN OUT --runs N`";
  RIM_CHECK(!c.half || c.format == "onnx")
      << "rim export: --half is supported for --format onnx only (the TorchScript archive is "
         "traced on the CPU, where LibTorch 1.13 has no float16 convolution)";
#ifndef RIM_HAVE_ONNX
  RIM_CHECK(c.format != "onnx")
      << "rim export: this build has no ONNX writer (libonnx-dev was missing at configure time; "
         "scripts/setup installs it, then rebuild)";
#endif
  RIM_CHECK(global.device == "cpu")
      << "rim export traces on the CPU (the archive's factory ops are CPU-bound); got --device "
      << global.device;
  // A calibration to carry is read (and its backend checked) before any model is built.
  std::optional<localize::Calibration> calibration;
  if (!c.calibration.empty()) {
    calibration = localize::Calibration::Load(c.calibration);
    RIM_CHECK(calibration->backend == "rim")
        << "rim export: --calibration " << c.calibration
        << " refused: the calibration was fitted for backend " << calibration->backend
        << "; an export carries a calibration of the rim backend (rim calibrate --backend rim)";
    RIM_CHECK(!calibration->model.empty())
        << "rim export: --calibration " << c.calibration
        << " refused: it does not record the model it was fitted for (written by an older rim "
           "calibrate); fit it again with rim calibrate";
  }
  CheckOutputsAgainstInputs(
      "rim export",
      {c.model, c.sources.retriever, c.sources.student, c.sources.detector, c.calibration},
      {c.out, c.save_model});
  CheckOutputsAreNotDatabaseFiles("rim export", {c.out, c.save_model});
  // The output folders are made here (a fresh run folder, as in scripts/demo), each output file
  // locked against a second writer (data/core/lock.h).
  const OutputLock out_lock = OutputLock::File(c.out, "rim export");
  const OutputLock model_lock =
      c.save_model.empty() ? OutputLock() : OutputLock::File(c.save_model, "rim export");
  c.options.dense = !c.no_dense;
  c.options.describe = !c.no_describe;
  nets::RimModel model{nullptr};
  if (!c.model.empty()) {
    RIM_CHECK(c.sources.retriever.empty() && c.sources.student.empty() &&
              c.sources.detector.empty())
        << "give either --model (one RimModel file) or the parts (--retriever/--student/"
           "--detector), not both";
    model = nets::LoadRimModel(c.model);
  } else {
    model = nets::BuildRimModel(c.sources);
  }
  if (calibration) {
    // The export's features are the model's at the export size and keypoints: the calibration
    // must have been fitted on those (its precision is checked when the export localizes).
    const auto fitted = calibration->model;
    const std::string precision = fitted.count("precision") ? fitted.at("precision") : "fp32";
    const std::string mismatch = localize::ModelDescriptionMismatch(
        fitted,
        localize::RimModelDescription(deploy::RimWeightsFingerprint(model), c.options.width,
                                      c.options.height, c.options.num_keypoints, precision));
    RIM_CHECK(mismatch.empty()) << "rim export: --calibration " << c.calibration
                                << " refused: the calibration was fitted for another rim model "
                                   "or input than this export: "
                                << mismatch;
    c.options.calibration_json = calibration->ToJson();
    spdlog::info("rim export: carrying the calibration {} (target {} m / {} deg, {} queries)",
                 c.calibration, calibration->target_m, calibration->target_deg,
                 calibration->queries);
  }
  if (!c.save_model.empty()) {
    nets::SaveRimModel(model, c.save_model);
    spdlog::info("RIM model checkpoint -> {}", c.save_model);
  }
#ifdef RIM_HAVE_ONNX
  if (c.format == "onnx") {
    deploy::OnnxExportOptions onnx_options;
    onnx_options.half = c.half;
    deploy::ExportInfo info = deploy::ExportRimModelOnnx(model, c.options, onnx_options, c.out);
    spdlog::info(
        "exported ONNX (opset 17, {}) {}x{} batch {} ({} keypoints; outputs {}) -> {}; "
        "onnx::checker and shape inference passed (run it with ONNX Runtime: README, "
        "\"ONNX export\")",
        c.half ? "float16" : "float32", info.height, info.width, info.batch, info.num_keypoints,
        fmt::join(info.outputs, ", "), c.out);
    if (info.num_keypoints > 3840) {
      spdlog::warn("TensorRT's TopK takes k <= 3840; this graph asks for {}", info.num_keypoints);
    }
    return;
  }
#endif
  deploy::ExportInfo info = deploy::ExportRimModel(model, c.options, c.out);
  spdlog::info("exported {}x{} batch {} ({} keypoints; outputs {}) -> {}", info.height, info.width,
               info.batch, info.num_keypoints, fmt::join(info.outputs, ", "), c.out);
  if (!c.check && c.time_runs == 0) return;
  // --time-runs reports the archive's peak RSS as an application running it has it, not the
  // export's: the modules go first (unless --check needs them), the allocator's free pages are
  // handed back and VmHWM is reset before the archive is loaded.
  const int64_t export_peak = PeakRssBytes();
  int64_t rss_before = -1;
  bool peak_reset = false;
  if (c.time_runs > 0) {
    if (!c.check) model = nullptr;
    ReleaseFreeMemory();
    rss_before = RssBytes();
    peak_reset = ResetPeakRss();
  }
  deploy::ExportedRimModel exported(c.out);
  torch::manual_seed(1);
  const at::Tensor x = torch::randn({info.batch, 3, info.height, info.width});
  c10::InferenceMode guard;
  if (c.time_runs > 0) {
    // The frozen archive as an application runs it: 2 untimed passes, then the median.
    for (int i = 0; i < 2; ++i) exported.forward(x);
    std::vector<double> ms;
    for (int i = 0; i < c.time_runs; ++i) {
      const auto t0 = std::chrono::steady_clock::now();
      exported.forward(x);
      ms.push_back(
          std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
    }
    std::sort(ms.begin(), ms.end());
    const size_t n = ms.size();
    const double median = n % 2 ? ms[n / 2] : (ms[n / 2 - 1] + ms[n / 2]) / 2;
    spdlog::info(
        "LibTorch {} on the archive: median {:.2f} ms over {} runs ({} intra-op thread(s), "
        "2 warm-up)",
        TORCH_VERSION, median, n, at::get_num_threads());
    constexpr double kMiB = 1024.0 * 1024.0;
    if (peak_reset) {
      spdlog::info(
          "peak RSS {:.0f} MiB (VmHWM from loading the archive to the last run, {:.0f} MiB "
          "resident before it{}; the export's peak {:.0f} MiB)",
          PeakRssBytes() / kMiB, rss_before / kMiB, c.check ? ", the modules kept for --check" : "",
          export_peak / kMiB);
    } else {
      spdlog::info(
          "peak RSS {:.0f} MiB (the whole process, the export included: VmHWM could not "
          "be reset)",
          PeakRssBytes() / kMiB);
    }
    if (!c.check) return;
  }
  nets::RimOutput a = model->forward(x, info.num_keypoints, c.options.describe);
  nets::RimOutput b = exported.forward(x);
  spdlog::info(
      "check on a random input: max |archive - modules| global {:.3g}, dense {:.3g}, keypoints "
      "{:.3g}, scores {:.3g}, descriptors {:.3g}",
      MaxAbsDiff(a.global, b.global), c.options.dense ? MaxAbsDiff(a.dense, b.dense) : 0.0,
      MaxAbsDiff(a.keypoints, b.keypoints), MaxAbsDiff(a.scores, b.scores),
      MaxAbsDiff(a.descriptors, b.descriptors));
}

}  // namespace

void AddExportCommands(CLI::App& app, const GlobalOptions& global) {
  auto c = std::make_shared<ExportCommand>();
  auto* cmd = app.add_subcommand(
      "export",
      "frozen TorchScript archive (or ONNX graph, --format onnx) of the RIM model (image -> "
      "global descriptor, dense map, keypoints, scores, descriptors at the keypoints)");
  cmd->footer(
      "The archive's input is a (batch, 3, H, W) float32 RGB tensor normalised with the mean/std "
      "stored in it; its size is fixed at export. Metadata: extra/rim.json (and the string "
      "attribute rim_metadata); with --calibration, extra/calibration.json.\n"
      "C++: rim::deploy::ExportedRimModel(path).forward(x), or torch::jit::load(path).\n"
      "Python (untested here): extra = {'rim.json': ''}; m = torch.jit.load('rim.pt', "
      "_extra_files=extra); info = json.loads(extra['rim.json']); outs = dict(zip(info['outputs'], "
      "m(x)))");
  cmd->add_option("--out", c->out, "output file (.pt archive, or .onnx with --format onnx)")
      ->required();
  cmd->add_option("--format", c->format,
                  "torchscript (frozen archive) or onnx (opset 17: ONNX Runtime, TensorRT, "
                  "OpenVINO)")
      ->capture_default_str();
  cmd->add_flag("--half", c->half,
                "--format onnx: float16 weights and activations (input and outputs float32)");
  cmd->add_option("--model", c->model, "one-file RimModel checkpoint (rim export --save-model)");
  cmd->add_option("--retriever", c->sources.retriever,
                  "retriever weights: dino_salad.ckpt or our safetensors (empty: random)");
  cmd->add_option("--student", c->sources.student, "RIM student decoder weights (empty: random)");
  cmd->add_option("--detector", c->sources.detector,
                  "detector weights: dedode_detector_L.pth or safetensors (empty: random)");
  cmd->add_option("--preset", c->sources.preset, "shapes of the parts without weights: paper, tiny")
      ->capture_default_str();
  AddSeedOption(cmd, c->sources.seed, "the random weights");
  cmd->add_option("--save-model", c->save_model, "also write the assembled RimModel safetensors");
  cmd->add_option("--calibration", c->calibration,
                  "carry this confidence calibration of rim calibrate --backend rim (fitted on "
                  "this model at the export's size and keypoints): extra/calibration.json of the "
                  "archive (rim localize uses it without --calibration), metadata_props "
                  "rim.calibration.json of an ONNX file");
  c->sizes = std::make_unique<ImageSizeOptions>(cmd, c->options.height, c->options.width, 0,
                                                "multiple of 14; fixed in the export");
  cmd->add_option("--batch", c->options.batch, "images per call")->capture_default_str();
  cmd->add_option("--num-keypoints", c->options.num_keypoints,
                  "detector top-k (0: global + dense only)")
      ->capture_default_str();
  cmd->add_flag("--no-dense", c->no_dense, "leave the dense map out of the outputs");
  cmd->add_flag("--no-describe", c->no_describe, "leave descriptors at keypoints out");
  cmd->add_option("--time-runs", c->time_runs,
                  "after writing a TorchScript archive, time N forwards of it in LibTorch (median "
                  "and peak RSS; set --threads to compare with ONNX Runtime's intra-op threads)");
  cmd->add_flag(
         "--check,!--no-check", c->check,
         "reload the TorchScript archive and compare it with the C++ modules on a random input "
         "(an ONNX file always passes onnx::checker and shape inference before it is "
         "written; tests/infer/export/onnx_test.cc compares it in ONNX Runtime)")
      ->capture_default_str();
  cmd->callback([c, cmd, &global] { RunExport(*c, global, *cmd); });
  RequireFiniteFloats(app);  // no inf or NaN in any float option (data/core/cli_checks.h)
}

}  // namespace rim
