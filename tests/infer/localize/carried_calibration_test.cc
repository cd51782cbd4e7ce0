// Issue 31: the export carries the calibration. `rim export --calibration FILE` stores rim
// calibrate's file in the TorchScript archive (extra/calibration.json) and in an ONNX file's
// metadata_props ("rim.calibration.json"); `rim localize` and `rim eval` on the archive use it
// when no --calibration is given, an explicit --calibration wins, and a calibration of another
// backend, model, input size, keypoints or target error is refused naming the mismatch, at export
// and at localization. On a small rendered world with a tiny random RIM model.
#include <gtest/gtest.h>
#include <torch/torch.h>

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <random>
#include <sstream>

#include "data/core/check.h"
#include "data/core/fs.h"
#include "data/dbbuild/build.h"
#include "data/db/database.h"
#include "data/db/queries.h"
#include "data/mesh/world.h"
#include "data/render/renderer.h"
#include "data/render/sampler.h"
#include "infer/export/commands.h"
#include "infer/export/exported_rim.h"
#include "infer/localize/commands.h"
#include "infer/localize/confidence.h"
#include "infer/localize/features.h"
#include "infer/nets/rim_model.h"
#include "tests/cli_util.h"
#include "tests/test_util.h"
#ifdef RIM_HAVE_ONNX
#include "infer/export/onnx_graph.h"
#endif

namespace rim::localize {
namespace {
namespace fs = std::filesystem;

constexpr int kSize = 112;
constexpr int kKeypoints = 64;

struct Fixture {
  std::string root, db, queries, model;
  std::string calibration;  // cal.json: fitted "for" the model at kSize / kKeypoints
  std::string carrying;     // archive exported with --calibration calibration
  std::string plain;        // archive exported without
  Calibration cal;
  std::string weights;  // deploy::RimWeightsFingerprint of the model
};

// A calibration of the eleven features on a planted problem (the values do not matter here).
Calibration Planted() {
  const size_t d = ConfidenceFeatureNames().size();
  std::mt19937_64 rng(3);
  std::normal_distribution<double> g(0, 1);
  std::uniform_real_distribution<double> u(0, 1);
  std::vector<ConfidenceFeatures> fs;
  std::vector<int> y;
  for (int i = 0; i < 200; ++i) {
    ConfidenceFeatures f;
    f.posed = true;
    for (size_t j = 0; j < d; ++j) f.values.push_back(g(rng));
    y.push_back(u(rng) < 1 / (1 + std::exp(-(f.values[0] - f.values[10]))));
    fs.push_back(f);
  }
  Calibration c = FitCalibration(fs, y, {});
  c.backend = "rim";
  return c;
}

std::string ExportError(const std::vector<std::string>& args) {
  return test::CommandError(&AddExportCommands, args);
}
std::string LocalizeError(const std::vector<std::string>& args) {
  return test::CommandError(&AddLocalizeCommands, args);
}

#define EXPECT_HAS(text, words) \
  EXPECT_NE((text).find(words), std::string::npos) << "message: " << (text)

Fixture& TheFixture() {
  static Fixture* fx = [] {
    auto* f = new Fixture;
    f->root = test::MakeTempDir("carried-calibration");
    f->db = f->root + "/db";
    f->queries = f->root + "/queries";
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
    b.camera = PinholeCamera::FromHorizontalFov(360, 240, 60.0);
    b.image_format = "png";
    b.progress = false;
    BuildDatabase(renderer, GridViews(mesh.area, g), f->db, b);
    fs::create_directories(f->queries + "/images");
    const PinholeCamera qcam = PinholeCamera::FromHorizontalFov(320, 240, 66.0);
    const Eigen::Vector3d spots[] = {{6, -5, 0}, {-28, 22, 0}, {35, 33, 0}};
    std::vector<QueryRow> rows;
    for (int i = 0; i < 3; ++i) {
      Geodetic at = mesh.area.EnuToGeodetic(spots[i]);
      at.h_m = 555 + 4 * i;
      const Rigid3d pose = EcefFromCamPose(at, YawPitchRoll{10.0 * i, -84, 1});
      const RenderedView v = renderer.Render(qcam, pose);
      cv::Mat rgb(v.height, v.width, CV_8UC3, const_cast<uint8_t*>(v.rgb.data())), bgr;
      cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
      const std::string name = "images/q" + std::to_string(i) + ".png";
      cv::imwrite(f->queries + "/" + name, bgr);
      rows.push_back({"q" + std::to_string(i), name, qcam, pose});
    }
    WriteQueriesCsv(f->queries + "/queries.csv", rows);

    nets::RimModelSources src;
    src.preset = "tiny";
    src.seed = 5;
    nets::RimModel model = nets::BuildRimModel(src);
    model->eval();
    f->model = f->root + "/model.safetensors";
    nets::SaveRimModel(model, f->model);
    f->weights = deploy::RimWeightsFingerprint(model);
    f->cal = Planted();
    f->cal.model = RimModelDescription(f->weights, kSize, kSize, kKeypoints, "fp32");
    f->calibration = f->root + "/cal.json";
    f->cal.Save(f->calibration);
    f->carrying = f->root + "/carrying.pt";
    f->plain = f->root + "/plain.pt";
    const std::vector<std::string> base = {"export",
                                           "--model",
                                           f->model,
                                           "--size",
                                           std::to_string(kSize),
                                           "--num-keypoints",
                                           std::to_string(kKeypoints),
                                           "--no-check"};
    std::vector<std::string> a = base, p = base;
    a.insert(a.end(), {"--calibration", f->calibration, "--out", f->carrying});
    p.insert(p.end(), {"--out", f->plain});
    RIM_CHECK(ExportError(a).empty()) << ExportError(a);
    RIM_CHECK(ExportError(p).empty()) << ExportError(p);
    return f;
  }();
  return *fx;
}

std::vector<nlohmann::json> Lines(const std::string& path) {
  std::vector<nlohmann::json> out;
  std::ifstream in(path);
  std::string line;
  while (std::getline(in, line))
    if (!line.empty()) out.push_back(nlohmann::json::parse(line));
  return out;
}

// The rim backend describes its model without the file's path: a checkpoint and its export agree.
TEST(CarriedCalibration, CheckpointAndArchiveDescribeTheSameModel) {
  Fixture& f = TheFixture();
  BackendOptions a;
  a.kind = LocalMethod::kRim;
  a.rim_model = f.model;
  a.height = a.width = kSize;
  a.num_keypoints = kKeypoints;
  BackendOptions b = a;
  b.rim_model = f.carrying;
  b.height = b.width = 56;  // the archive fixes its own size and keypoints
  const auto checkpoint = MakeBackend(a), archive = MakeBackend(b);
  EXPECT_EQ(checkpoint->ModelDescription(), f.cal.model);
  EXPECT_EQ(archive->ModelDescription(), f.cal.model);
  EXPECT_NE(checkpoint->Identity().fingerprint, archive->Identity().fingerprint);
  EXPECT_EQ(checkpoint->CarriedCalibration(), "");
  EXPECT_NE(archive->CarriedCalibration(), "");
  a.num_keypoints = 32;
  EXPECT_EQ(MakeBackend(a)->ModelDescription().at("keypoints"), "32");
}

TEST(CarriedCalibration, TheArchiveCarriesIt) {
  Fixture& f = TheFixture();
  const deploy::ExportedRimModel carrying(f.carrying), plain(f.plain);
  EXPECT_EQ(carrying.info().weights_fingerprint, f.weights);
  EXPECT_EQ(plain.info().weights_fingerprint, f.weights);
  EXPECT_EQ(plain.calibration_json(), "");
  const Calibration c = Calibration::FromJson(carrying.calibration_json(), "carried");
  EXPECT_EQ(c.backend, "rim");
  EXPECT_EQ(c.model, f.cal.model);
  EXPECT_EQ(c.logistic.weights, f.cal.logistic.weights);
  EXPECT_EQ(c.isotonic.x, f.cal.isotonic.x);
  EXPECT_EQ(c.isotonic.y, f.cal.isotonic.y);
  EXPECT_DOUBLE_EQ(c.target_m, 5);
}

// rim export refuses a calibration it cannot vouch for, before writing anything.
TEST(CarriedCalibration, ExportRefusesAnotherBackendModelOrInput) {
  Fixture& f = TheFixture();
  const std::string dir = test::MakeTempDir("carried-calibration-refused");
  const std::string out = dir + "/rim.pt";
  auto with = [&](const Calibration& c, int keypoints = kKeypoints) {
    const std::string path = dir + "/cal.json";
    c.Save(path);
    return ExportError({"export", "--model", f.model, "--size", std::to_string(kSize),
                        "--num-keypoints", std::to_string(keypoints), "--no-check", "--calibration",
                        path, "--out", out});
  };
  Calibration sift = f.cal;
  sift.backend = "sift";
  EXPECT_HAS(with(sift),
             "the calibration was fitted for backend sift; an export carries a "
             "calibration of the rim backend");
  Calibration old = f.cal;
  old.model.clear();
  EXPECT_HAS(with(old), "does not record the model it was fitted for");
  Calibration other = f.cal;
  other.model["weights"] = "0123456789abcdef";
  EXPECT_HAS(with(other), "weights 0123456789abcdef (this run: " + f.weights + ")");
  Calibration small = f.cal;
  small.model["input"] = "56x56";
  EXPECT_HAS(with(small), "input 56x56 (this run: 112x112)");
  EXPECT_HAS(with(f.cal, 32), "keypoints 64 (this run: 32)");
  EXPECT_HAS(ExportError({"export", "--model", f.model, "--calibration", "/nonexistent/cal.json",
                          "--out", out}),
             "/nonexistent/cal.json");
  EXPECT_FALSE(fs::exists(out));
}

#ifdef RIM_HAVE_ONNX
TEST(CarriedCalibration, OnnxMetadataCarriesIt) {
  Fixture& f = TheFixture();
  const std::string out = test::MakeTempDir("carried-calibration-onnx") + "/rim.onnx";
  const std::string e =
      ExportError({"export", "--format", "onnx", "--model", f.model, "--size",
                   std::to_string(kSize), "--num-keypoints", std::to_string(kKeypoints),
                   "--calibration", f.calibration, "--out", out});
  ASSERT_EQ(e, "");
  const deploy::OnnxFileInfo info = deploy::ReadOnnxFile(out);
  const Calibration c = Calibration::FromJson(info.metadata.at("rim.calibration.json"), "onnx");
  EXPECT_EQ(c.model, f.cal.model);
  EXPECT_EQ(c.isotonic.y, f.cal.isotonic.y);
  EXPECT_EQ(nlohmann::json::parse(info.metadata.at("rim.json")).at("weights_fingerprint"),
            f.weights);
}
#endif

// rim localize on the archive: the carried calibration without --calibration, the explicit one
// when given, refusals naming the mismatch.
TEST(CarriedCalibration, LocalizeUsesItAndAnExplicitCalibrationWins) {
  Fixture& f = TheFixture();
  const std::string dir = test::MakeTempDir("carried-calibration-localize");
  const std::vector<std::string> index = {"index", "--db",        f.db,      "--backend",
                                          "rim",   "--rim-model", f.carrying};
  ASSERT_EQ(LocalizeError(index), "");
  // --match-threshold 0: the random tiny model's matches pass, so some query gets a pose.
  auto localize = [&](const std::string& out, std::vector<std::string> more) {
    std::vector<std::string> args = {
        "localize",  "--db",  f.db,           "--queries", f.queries,
        "--backend", "rim",   "--rim-model",  f.carrying,  "--match-threshold",
        "0",         "--out", dir + "/" + out};
    args.insert(args.end(), more.begin(), more.end());
    return LocalizeError(args);
  };
  // The carried calibration, with the reject option.
  ASSERT_EQ(localize("carried.jsonl", {"--min-confidence", "0.5"}), "");
  const auto carried = Lines(dir + "/carried.jsonl");
  ASSERT_EQ(carried.size(), 3u);
  for (const auto& l : carried) {
    ASSERT_TRUE(l.contains("confidence")) << l.dump();
    const double c = l["confidence"].get<double>();
    EXPECT_GE(c, 0.0);
    EXPECT_LE(c, 1.0);
    EXPECT_EQ(l["accepted"].get<bool>(), l["ok"].get<bool>() && c >= 0.5) << l.dump();
  }
  // The same file given explicitly gives the same confidences.
  ASSERT_EQ(localize("explicit.jsonl", {"--calibration", f.calibration}), "");
  const auto expl = Lines(dir + "/explicit.jsonl");
  ASSERT_EQ(expl.size(), carried.size());
  for (size_t i = 0; i < expl.size(); ++i)
    EXPECT_EQ(expl[i]["confidence"], carried[i]["confidence"]);
  // An explicit calibration wins: a constant isotonic map gives its value to every pose.
  Calibration constant = f.cal;
  constant.isotonic.x = {0.0};
  constant.isotonic.y = {0.125};
  constant.Save(dir + "/constant.json");
  ASSERT_EQ(localize("wins.jsonl", {"--calibration", dir + "/constant.json"}), "");
  int posed = 0;
  for (const auto& l : Lines(dir + "/wins.jsonl")) {
    EXPECT_EQ(l["confidence"].get<double>(), l["ok"].get<bool>() ? 0.125 : 0.0) << l.dump();
    posed += l["ok"].get<bool>();
  }
  if (posed == 0) std::printf("note: no query got a pose; the constant map is not exercised\n");
  // ... and its target error is the one checked: 3 m / 3 deg runs with it, not with the carried.
  Calibration tight = f.cal;
  tight.target_m = tight.target_deg = 3;
  tight.Save(dir + "/tight.json");
  EXPECT_EQ(localize("tight.jsonl", {"--calibration", dir + "/tight.json", "--target-m", "3",
                                     "--target-deg", "3"}),
            "");
  // A mismatch is refused naming it: the carried calibration's target error ...
  EXPECT_HAS(localize("x.jsonl", {"--target-m", "3"}),
             "rim localize: the calibration carried by " + f.carrying +
                 " refused: the calibration was fitted for a target error of 5 m / 5 deg, this "
                 "run asks for 3 m / 5 deg");
  // ... its precision ...
  EXPECT_HAS(localize("x.jsonl", {"--precision", "bf16"}), "precision fp32 (this run: bf16)");
  // ... and an explicit calibration of another model.
  Calibration other = f.cal;
  other.model["weights"] = "0123456789abcdef";
  other.Save(dir + "/other.json");
  EXPECT_HAS(localize("x.jsonl", {"--calibration", dir + "/other.json"}),
             "--calibration " + dir +
                 "/other.json refused: the calibration was fitted for "
                 "another rim model: weights 0123456789abcdef");
  EXPECT_FALSE(fs::exists(dir + "/x.jsonl"));
  // An archive without a calibration: --min-confidence needs one.
  const std::string e =
      LocalizeError({"localize", "--db", f.db, "--queries", f.queries, "--backend", "rim",
                     "--rim-model", f.plain, "--out", dir + "/y.jsonl", "--min-confidence", "0.5"});
  EXPECT_HAS(e, f.plain + " carries no calibration");
  // rim eval reports the carried calibration's confidence evaluation.
  ASSERT_EQ(LocalizeError({"eval", "--db", f.db, "--queries", f.queries, "--backend", "rim",
                           "--rim-model", f.carrying, "--report", dir + "/report", "--latency-k",
                           "1", "--warmup", "0", "--latency-queries", "1"}),
            "");
  const std::string report = ReadFileToString(dir + "/report/report.json");
  EXPECT_HAS(report, "\"confidence\"");
}

}  // namespace
}  // namespace rim::localize
