#include "infer/nets/commands.h"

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
#include "infer/nets/encode.h"
#include "infer/nets/foundation.h"
#include "infer/weights/safetensors.h"

namespace rim {

void AddNetsCommands(CLI::App& app, const GlobalOptions& global) {
  {
    auto dir = std::make_shared<std::string>();
    auto record = std::make_shared<bool>(false);
    auto* fp = app.add_subcommand(
        "fingerprint",
        "check (or --record) what the foundation weights of a folder compute on a fixed image");
    fp->add_option("DIR", *dir,
                   "folder with retriever, teacher_descriptor, teacher_detector .safetensors")
        ->required();
    fp->add_flag("--record", *record, "write DIR/fingerprint.safetensors instead of checking it");
    fp->callback([dir, record] {
      if (*record) {
        weights::WriteSafetensors(
            *dir + "/fingerprint.safetensors", nets::ComputeFingerprint(*dir),
            {{"what",
              "rim fingerprint: outputs of the foundation weights on FingerprintImage(112)"}});
        spdlog::info("fingerprint -> {}/fingerprint.safetensors", *dir);
        return;
      }
      const nets::FingerprintCheck c = nets::CheckFingerprint(*dir);
      RIM_CHECK(c.ok) << *dir << ": " << c.message;
      spdlog::info("{}: the weights reproduce their fingerprint ({})", *dir, c.message);
    });
  }
  auto opts = std::make_shared<nets::EncodeOptions>();
  auto* encode = app.add_subcommand(
      "encode", "global SALAD descriptors (8448-d at paper size) for a folder of images");
  encode->add_option("--weights", opts->weights,
                     "checkpoint: dino_salad.ckpt (.pth/.ckpt) or our .safetensors");
  encode->add_option("--model", opts->model,
                     "preset (paper, tiny, vits14/vitb14/vitl14/vitg14); without --weights the "
                     "weights are random (smoke tests)");
  encode->add_option("--images", opts->images, "folder of images")->required();
  encode->add_option("--out", opts->out, "output .safetensors (descriptors + image names)")
      ->required();
  auto size =
      std::make_shared<ImageSizeOptions>(encode, opts->height, opts->width, 14, "multiple of 14");
  encode->add_option("--batch", opts->batch, "images per forward pass")->capture_default_str();
  AddPrecisionFlag(encode, opts->precision,
                   "fp32 | bf16 (autocast; ~1.7x faster on AVX512-BF16 CPUs)");
  encode->add_flag("--recursive", opts->recursive, "include images in sub-folders");
  AddSeedOption(encode, opts->seed, "the random weights without --weights");
  encode->callback([opts, size, &global] {
    size->Resolve("encode");
    RIM_CHECK(opts->batch >= 1) << "rim encode: --batch must be at least 1, got " << opts->batch;
    opts->device = ParseDevice(global.device);
    opts->progress = !global.quiet;
    CheckOutputsAgainstInputs("rim encode", {opts->weights, opts->images}, {opts->out},
                              {opts->recursive ? opts->images : std::string()});
    CheckOutputsAreNotDatabaseFiles("rim encode", {opts->out});
    const OutputLock lock = OutputLock::File(opts->out, "rim encode");
    nets::EncodeResult r = nets::EncodeFolder(*opts);
    nets::WriteDescriptors(opts->out, r, *opts);
    spdlog::info("encoded {} images -> {} ({} x {})", r.names.size(), opts->out,
                 r.descriptors.size(0), r.descriptors.size(1));
  });
  RequireFiniteFloats(app);  // no inf or NaN in any float option (data/core/cli_checks.h)
}

}  // namespace rim
