#include "infer/localize/backend_cli.h"

#include <CLI/CLI.hpp>

#include <algorithm>
#include <cmath>
#include <functional>
#include <map>
#include <set>
#include <utility>

#include "data/core/check.h"
#include "data/core/cli_options.h"
#include "infer/core/cli.h"
#include "infer/core/device.h"
#include "infer/localize/build_index.h"

namespace rim::localize {
namespace {

// The group, in the order of --help: each flag with the function that adds it.
using AddFlag = std::function<void(CLI::App*, BackendArgs&)>;
const std::vector<std::pair<std::string, AddFlag>>& Group() {
  static const std::vector<std::pair<std::string, AddFlag>> group = {
      {"--db",
       [](CLI::App* c, BackendArgs& s) {
         c->add_option("--db", s.db,
                       "reference database folder (views.csv, area.json, images, coords)")
             ->required();
       }},
      {"--backend",
       [](CLI::App* c, BackendArgs& s) {
         const auto& methods = LocalMethodChoices();
         c->add_option("--backend", s.backend.kind,
                       "local features: sift | separate | rim (default sift)")
             ->transform(CLI::CheckedTransformer(
                 std::map<std::string, LocalMethod>(methods.begin(), methods.end())));
       }},
      {"--index",
       [](CLI::App* c, BackendArgs& s) {
         c->add_option("--index", s.index, "index folder (default <db>/index-<backend>)");
       }},
      {"--retriever",
       [](CLI::App* c, BackendArgs& s) {
         c->add_option("--retriever", s.backend.retriever,
                       "SALAD weights (dino_salad.ckpt or ours) for sift/separate");
       }},
      {"--retriever-model",
       [](CLI::App* c, BackendArgs& s) {
         c->add_option("--retriever-model", s.backend.retriever_model,
                       "retriever preset without weights (random init: smoke runs)");
       }},
      {"--detector",
       [](CLI::App* c, BackendArgs& s) {
         c->add_option("--detector", s.backend.detector,
                       "separate: DeDoDe detector weights (dedode_detector_L.pth)");
       }},
      {"--descriptor",
       [](CLI::App* c, BackendArgs& s) {
         c->add_option("--descriptor", s.backend.descriptor,
                       "separate: DeDoDe descriptor weights (dedode_descriptor_G.pth)");
       }},
      {"--dinov2",
       [](CLI::App* c, BackendArgs& s) {
         c->add_option("--dinov2", s.backend.dinov2, "separate: ViT-L/14 weights for descriptor G");
       }},
      {"--rim-model",
       [](CLI::App* c, BackendArgs& s) {
         c->add_option(
             "--rim-model", s.backend.rim_model,
             "rim: RimModel checkpoint (.safetensors) or the archive of rim export (.pt)");
       }},
      {"--rim-preset",
       [](CLI::App* c, BackendArgs& s) {
         c->add_option("--rim-preset", s.backend.rim_preset,
                       "rim without --rim-model: random-init model of this preset (tiny | "
                       "paper; smoke runs only)");
       }},
      {"--separate-preset",
       [](CLI::App* c, BackendArgs& s) {
         c->add_option("--separate-preset", s.backend.separate_preset,
                       "separate without --detector/--descriptor: random-init DeDoDe of this "
                       "preset (tiny | paper; smoke runs only)");
       }},
      {"--size",
       [](CLI::App* c, BackendArgs& s) {
         c->add_option("--size", s.backend.height, "network input side (multiple of 14)")
             ->capture_default_str();
       }},
      {"--keypoints",
       [](CLI::App* c, BackendArgs& s) {
         c->add_option("--keypoints", s.backend.num_keypoints, "keypoints per image")
             ->capture_default_str();
       }},
      {"--sift-ratio",
       [](CLI::App* c, BackendArgs& s) {
         c->add_option("--sift-ratio", s.backend.sift_ratio, "sift: Lowe ratio (1 disables)")
             ->capture_default_str();
       }},
      {"--sift-max-side",
       [](CLI::App* c, BackendArgs& s) {
         c->add_option("--sift-max-side", s.backend.sift_max_side,
                       "sift: images with a longer side are downscaled to it first (the paper "
                       "runs every matcher at the network's input size: --sift-max-side = --size)")
             ->capture_default_str();
       }},
      {"--seed",
       [](CLI::App* c, BackendArgs& s) {
         AddSeedOption(c, s.backend.seed, "the random-init weights of smoke runs");
       }},
      {"--match-threshold",
       [](CLI::App* c, BackendArgs& s) {
         c->add_option("--match-threshold", s.backend.dual_softmax.threshold,
                       "separate/rim: dual-softmax match threshold (a match needs P above it; "
                       "DeDoDe's 0.01)")
             ->capture_default_str();
       }},
      {"--refine-px",
       [](CLI::App* c, BackendArgs& s) {
         c->add_option("--refine-px", s.backend.refine_px,
                       "separate/rim: featuremetric refinement of the matched query points within "
                       "this many network-input pixels (0: the detector's keypoints)")
             ->capture_default_str();
       }},
      {"--precision",
       [](CLI::App* c, BackendArgs& s) {
         AddPrecisionFlag(c, s.backend.precision,
                          "network precision: fp32 | bf16 (autocast; same for index and queries)");
       }},
  };
  return group;
}

bool Has(const CLI::App* c, const char* flag) { return c->get_option_no_throw(flag) != nullptr; }
bool Given(const CLI::App* c, const char* flag) { return Has(c, flag) && c->count(flag) > 0; }

}  // namespace

void AddBackendOptions(CLI::App* c, BackendArgs& s, const std::vector<std::string>& only) {
  const std::set<std::string> wanted(only.begin(), only.end());
  size_t added = 0;
  for (const auto& [flag, add] : Group()) {
    if (!wanted.empty() && !wanted.count(flag)) continue;
    add(c, s);
    ++added;
  }
  RIM_CHECK(wanted.empty() || added == wanted.size())
      << "AddBackendOptions: a flag of `only` is not in the backend group";
}

void CheckBackendFlags(const CLI::App* c, const std::vector<LocalMethod>& kinds,
                       const std::string& command) {
  auto uses = [&](LocalMethod kind) {
    return std::find(kinds.begin(), kinds.end(), kind) != kinds.end();
  };
  const bool sift = uses(LocalMethod::kSift), separate = uses(LocalMethod::kSeparate),
             rim = uses(LocalMethod::kRim);
  const std::string which = "rim " + command + ": ";
  const bool rim_random = rim && !Given(c, "--rim-model");
  auto only = [&](const char* flag, bool applies, const char* who) {
    RIM_CHECK(!Given(c, flag) || applies) << which << flag << " applies to " << who << " only";
  };
  only("--sift-ratio", sift, "--backend sift");
  only("--sift-max-side", sift, "--backend sift");
  only("--descriptor", separate, "--backend separate");
  only("--dinov2", separate, "--backend separate");
  only("--separate-preset", separate, "--backend separate");
  only("--match-threshold", separate || rim, "--backend separate|rim");
  only("--refine-px", separate || rim, "--backend separate|rim");
  only("--rim-model", rim, "--backend rim");
  only("--rim-preset", rim, "--backend rim");
  only("--detector", separate || rim_random, "--backend separate (and rim with --rim-preset)");
  only("--retriever", sift || separate || rim_random,
       "--backend sift|separate (and rim with --rim-preset)");
  only("--retriever-model", sift || separate || rim_random,
       "--backend sift|separate (and rim with --rim-preset)");
  RIM_CHECK(!(Given(c, "--rim-model") && Given(c, "--rim-preset")))
      << which
      << "--rim-model and --rim-preset exclude each other (--rim-preset builds a random model)";
  RIM_CHECK(!rim || Given(c, "--rim-model") || Given(c, "--rim-preset"))
      << which
      << "--backend rim needs --rim-model (the RimModel checkpoint or the archive of rim export)"
      << (Has(c, "--rim-preset")
              ? "; --rim-preset tiny|paper builds a random-init model for smoke runs"
              : "");
  if (separate && !Given(c, "--separate-preset")) {
    RIM_CHECK(Given(c, "--detector") && Given(c, "--descriptor"))
        << which << "--backend separate needs --detector and --descriptor (dedode_detector_L.pth, "
        << "dedode_descriptor_G.pth with --dinov2)"
        << (Has(c, "--separate-preset")
                ? "; --separate-preset tiny|paper builds random-init ones for smoke runs"
                : "");
  }
}

void CheckBackendNumbers(const BackendOptions& b, const std::string& command) {
  RIM_CHECK(b.height >= 14 && b.height % 14 == 0)
      << "rim " << command << ": --size must be a positive multiple of 14, got " << b.height;
  RIM_CHECK(b.num_keypoints >= 1) << "rim " << command << ": --keypoints must be at least 1, got "
                                  << b.num_keypoints;
  RIM_CHECK(std::isfinite(b.refine_px) && b.refine_px >= 0 && b.refine_px <= kMaxRefinePx)
      << "rim " << command << ": --refine-px must be in [0, " << kMaxRefinePx
      << "] network pixels (0: no refinement), got " << b.refine_px;
}

void FinalizeBackend(BackendArgs& s, const GlobalOptions& g) {
  s.backend.width = s.backend.height;
  s.backend.device = ParseDevice(g.device);
  if (s.index.empty() && !s.db.empty())
    s.index = DefaultIndexDir(s.db, LocalMethodName(s.backend.kind));
}

}  // namespace rim::localize
