#include "infer/match/commands.h"

#include <CLI/CLI.hpp>
#include <spdlog/spdlog.h>

#include <memory>

#include "data/core/check.h"
#include "data/core/cli_checks.h"
#include "data/core/cli_options.h"
#include "data/core/lock.h"
#include "data/core/paths.h"
#include "infer/core/cli.h"
#include "infer/core/device.h"
#include "infer/match/pair_match.h"

namespace rim {

void AddMatchCommands(CLI::App& app, const GlobalOptions& global) {
  auto o = std::make_shared<match::PairMatchOptions>();
  auto* cmd = app.add_subcommand(
      "match", "match two images with DeDoDe B/G or the RIM student; CSV/JSON + side-by-side PNG");
  cmd->add_option("--image-a", o->image_a, "first image")->required();
  cmd->add_option("--image-b", o->image_b, "second image")->required();
  cmd->add_option("--out", o->out, "output folder (matches.csv, matches.json, matches.png)")
      ->required();
  cmd->add_option("--local", o->local, "local features: dedode-b, dedode-g or rim")
      ->capture_default_str();
  cmd->add_option("--weights", o->weights,
                  "dedode-b/g: dedode_descriptor_{B,G}.pth; rim: RimModel safetensors "
                  "(rim export --save-model); empty: random weights (smoke runs)");
  cmd->add_option("--detector", o->detector, "dedode-b/g: dedode_detector_L.pth");
  cmd->add_option("--dinov2", o->dinov2, "dedode-g: dinov2_vitl14_pretrain.pth");
  cmd->add_option("--preset", o->preset, "shapes of randomly initialised parts: paper, tiny")
      ->capture_default_str();
  AddSeedOption(cmd, o->seed, "the random weights");
  auto size = std::make_shared<ImageSizeOptions>(cmd, o->height, o->width, 0,
                                                 "multiple of 14; of 8 for --local dedode-b");
  cmd->add_option("--num-keypoints", o->num_keypoints, "keypoints per image")
      ->capture_default_str();
  cmd->add_option("--matcher", o->matcher, "dual-softmax or mnn")->capture_default_str();
  cmd->add_option("--inv-temperature", o->dual_softmax.inv_temperature,
                  "dual-softmax inverse temperature")
      ->capture_default_str();
  cmd->add_option("--threshold", o->dual_softmax.threshold, "dual-softmax threshold")
      ->capture_default_str();
  cmd->add_option("--max-draw", o->max_draw, "matches drawn (highest scores; 0: all)")
      ->capture_default_str();
  cmd->callback([o, size, &global] {
    size->Resolve("match");
    const std::vector<std::string> written = {o->out + "/matches.csv", o->out + "/matches.json",
                                              o->out + "/matches.png"};
    CheckOutputsAgainstInputs(
        "rim match", {o->image_a, o->image_b, o->weights, o->detector, o->dinov2}, written);
    CheckOutputsAreNotDatabaseFiles("rim match", written);
    o->device = ParseDevice(global.device);
    o->Check();  // before the output folder is made
    const OutputLock lock = OutputLock::Folder(o->out, "rim match");  // its three files
    match::PairMatchResult r = match::MatchImagePair(*o);
    match::WritePairMatches(*o, r);
    spdlog::info("{} keypoints / {} keypoints -> {} matches -> {}/matches.{{csv,json,png}}",
                 r.keypoints_a.size(0), r.keypoints_b.size(0), r.pairs.size(0), o->out);
  });
  RequireFiniteFloats(app);  // no inf or NaN in any float option (data/core/cli_checks.h)
}

}  // namespace rim
