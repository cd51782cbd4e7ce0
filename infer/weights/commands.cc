#include "infer/weights/commands.h"

#include <ATen/ATen.h>
#include <CLI/CLI.hpp>
#include <fmt/format.h>
#include <nlohmann/json.hpp>
#include <torch/script.h>

#include <algorithm>
#include <iostream>
#include <map>
#include <sstream>

#include "data/core/check.h"
#include "data/core/cli_checks.h"
#include "data/core/fs.h"
#include "data/core/lock.h"
#include "data/core/paths.h"
#include "infer/weights/load.h"
#include "infer/weights/model_info.h"
#include "infer/weights/safetensors.h"
#include "infer/weights/state_dict.h"

namespace rim {
namespace {

std::string ShapeString(const at::Tensor& t) {
  std::ostringstream s;
  s << t.sizes();
  return s.str();
}

std::string Human(double n) {
  if (n >= 1e9) return fmt::format("{:.2f} G", n / 1e9);
  if (n >= 1e6) return fmt::format("{:.2f} M", n / 1e6);
  if (n >= 1e3) return fmt::format("{:.1f} k", n / 1e3);
  return fmt::format("{}", n);
}

// PyTorch's names (torch.float16), not c10's (Half).
std::string DtypeName(at::ScalarType t) {
  switch (t) {
    case at::kFloat:
      return "float32";
    case at::kHalf:
      return "float16";
    case at::kBFloat16:
      return "bfloat16";
    case at::kDouble:
      return "float64";
    case at::kLong:
      return "int64";
    case at::kInt:
      return "int32";
    case at::kShort:
      return "int16";
    case at::kChar:
      return "int8";
    case at::kByte:
      return "uint8";
    case at::kBool:
      return "bool";
    default:
      return c10::toString(t);
  }
}

bool IsBuffer(const std::string& name) {
  for (const char* s : {"running_mean", "running_var", "num_batches_tracked"}) {
    const std::string suffix = std::string(".") + s;
    if (name.size() >= suffix.size() &&
        name.compare(name.size() - suffix.size(), suffix.size(), suffix) == 0) {
      return true;
    }
  }
  return false;
}

// A TorchScript archive (`rim export`'s .pt, torch.jit.save): its metadata file and its
// parameters and buffers. False when `path` is not one (the checkpoint's own error then stands).
bool PrintTorchScriptInfo(const std::string& path, bool summary, std::ostream& out) {
  torch::jit::ExtraFilesMap extra{{"rim.json", ""}, {"calibration.json", ""}};
  torch::jit::Module module;
  try {
    module = torch::jit::load(path, torch::kCPU, extra);
  } catch (const std::exception&) {
    return false;
  }
  out << "file:     " << path << " (" << Human(double(FileSize(path))) << "B)\n";
  out << "format:   TorchScript archive (torch.jit.save; rim export)\n";
  for (const auto& [k, v] : extra)
    if (!v.empty())
      out << "metadata: " << k << " = " << (v.size() > 200 ? v.substr(0, 200) + "..." : v) << "\n";
  int64_t params = 0, elements = 0, buffers = 0;
  std::vector<std::pair<std::string, at::Tensor>> tensors;
  for (const auto& p : module.named_parameters(/*recurse=*/true)) {
    ++params;
    elements += p.value.numel();
    tensors.emplace_back(p.name, p.value);
  }
  for (const auto& b : module.named_buffers(/*recurse=*/true)) {
    buffers += b.value.numel();
    tensors.emplace_back(b.name, b.value);
  }
  out << "tensors:  " << params << " parameters (" << Human(double(elements))
      << " elements), buffers " << buffers << " elements\n";
  if (summary) return true;
  out << "tensors:\n";
  size_t width = 0;
  for (const auto& [name, t] : tensors) width = std::max(width, name.size());
  for (const auto& [name, t] : tensors)
    out << fmt::format("  {:<{}}  {:<9} {}\n", name, width, DtypeName(t.scalar_type()),
                       ShapeString(t));
  return true;
}

void PrintInfo(const std::string& path, bool summary, std::ostream& out) {
  const uint64_t bytes = FileSize(path);
  weights::TensorFile file;
  try {
    file = weights::ReadTensorFile(path);
  } catch (const Error&) {
    // `rim export` writes TorchScript, whose zip entries the checkpoint reader does not take.
    if (PrintTorchScriptInfo(path, summary, out)) return;
    throw;
  }
  const weights::TensorMap& all = file.tensors;
  out << "file:     " << path << " (" << Human(double(bytes)) << "B)\n";
  out << "format:   "
      << (file.format == "pytorch" ? "PyTorch zip checkpoint (torch.save)" : "safetensors") << "\n";
  for (const auto& [k, v] : file.metadata) {
    out << "metadata: " << k << " = " << (v.size() > 200 ? v.substr(0, 200) + "..." : v) << "\n";
  }
  std::map<std::string, int64_t> dtypes;
  for (const auto& [name, t] : all.items()) dtypes[DtypeName(t.scalar_type())] += 1;
  std::string dtype_list;
  for (const auto& [d, n] : dtypes)
    dtype_list += fmt::format("{}{} x{}", dtype_list.empty() ? "" : ", ", d, n);
  out << "tensors:  " << all.size() << " (" << (dtype_list.empty() ? "none" : dtype_list) << ")\n";

  const weights::TensorMap model = weights::ExtractStateDict(all);
  if (model.size() != all.size()) {
    out << "training checkpoint: " << model.size() << " model tensors of " << all.size()
        << " (the rest is optimizer/loop state)\n";
  }
  int64_t buffers = 0;
  for (const auto& [name, t] : model.items()) {
    if (IsBuffer(name)) buffers += t.numel();
  }
  out << "elements: " << model.NumElements() << " (" << Human(double(model.NumElements())) << ")";
  if (buffers > 0) out << ", of which " << buffers << " in BatchNorm buffers";
  out << "\n";
  const auto models = weights::IdentifyModels(all);
  if (all.empty()) {
    out << "model:    none (no tensors)\n";
  } else if (models.empty()) {
    out << "model:    not a known model\n";
  } else {
    for (const auto& m : models) out << "model:    " << m << "\n";
  }
  out << "per top-level module:\n";
  for (const auto& c : weights::CountByTopLevelModule(model)) {
    out << fmt::format("  {:<32} {:>6} tensors {:>14} elements\n", c.name, c.tensors, c.elements);
  }
  if (summary) return;
  out << "tensors:\n";
  size_t width = 0;
  for (const auto& [name, t] : all.items()) width = std::max(width, name.size());
  for (const auto& [name, t] : all.items()) {
    out << fmt::format("  {:<{}}  {:<9} {}\n", name, width, DtypeName(t.scalar_type()),
                       ShapeString(t));
  }
}

// rim pack --meta KEY=VALUE for a key the loaders read: "config" must be a JSON object, the other
// JSON-valued keys JSON, "step" / "best_step" non-negative integers, and "model" (what the file
// says it is) a known model name that agrees with the input's own.
void CheckPackMeta(const std::string& key, const std::string& value,
                   const std::map<std::string, std::string>& before, const std::string& in) {
  const std::string where = "rim pack: --meta " + key + "=" + value.substr(0, 60);
  if (key == "config" || key == "options" || key == "metrics" || key == "best_metrics" ||
      key == "optim_steps") {
    const nlohmann::json j = nlohmann::json::parse(value, nullptr, /*allow_exceptions=*/false);
    RIM_CHECK(!j.is_discarded()) << where << ": the value of '" << key
                                 << "' must be JSON (the loaders parse it)";
    RIM_CHECK(key != "config" || j.is_object())
        << where << ": 'config' must be a JSON object (the model's configuration)";
  } else if (key == "step" || key == "best_step") {
    RIM_CHECK(!value.empty() && value.find_first_not_of("0123456789") == std::string::npos)
        << where << ": '" << key << "' must be a non-negative integer";
  } else if (key == "model") {
    static const char* const kModels[] = {"rim.student", "rim.vpr_model", "dedode.descriptor_g",
                                          "dedode.detector"};
    const bool known =
        std::find(std::begin(kModels), std::end(kModels), value) != std::end(kModels);
    RIM_CHECK(known) << where
                     << ": unknown model (rim.student, rim.vpr_model, dedode.descriptor_g, "
                        "dedode.detector)";
    const auto it = before.find("model");
    RIM_CHECK(it == before.end() || it->second == value)
        << where << ": " << in << " is a " << it->second << " checkpoint; its tensors do not "
        << "become a " << value << " by renaming";
  }
}

}  // namespace

void AddWeightsCommands(CLI::App& app, const GlobalOptions& global) {
  auto* info = app.add_subcommand(
      "info", "what a checkpoint (.pth/.pt/.ckpt/.bin/.safetensors) holds and which model it is");
  auto path = std::make_shared<std::string>();
  auto summary = std::make_shared<bool>(false);
  info->add_option("CHECKPOINT", *path, "checkpoint file")->required();
  info->add_flag("-s,--summary", *summary, "counts and model only, no tensor list");
  info->callback([path, summary] { PrintInfo(*path, *summary, std::cout); });

  // rim pack: a safetensors checkpoint rewritten for shipping (float16 floating tensors, extra
  // metadata such as the recipe and the git revision), every other tensor and key kept.
  auto* pack = app.add_subcommand(
      "pack", "rewrite a safetensors checkpoint: float16 weights, extra metadata");
  auto in = std::make_shared<std::string>(), out = std::make_shared<std::string>();
  auto half = std::make_shared<bool>(false);
  auto meta = std::make_shared<std::vector<std::string>>();
  pack->add_option("--in", *in, "input .safetensors")->required();
  pack->add_option("--out", *out, "output .safetensors (written atomically)")->required();
  pack->add_flag("--half", *half, "store floating-point tensors as float16 (loaders convert back)");
  pack->add_option("--meta", *meta, "KEY=VALUE metadata to add or replace (repeatable)");
  pack->callback([in, out, half, meta] {
    CheckOutputsAgainstInputs("rim pack", {*in}, {*out});
    CheckOutputsAreNotDatabaseFiles("rim pack", {*out});
    const OutputLock lock = OutputLock::File(*out, "rim pack");
    weights::SafetensorsFile f = weights::ReadSafetensors(*in);
    // The metadata first: a refused --meta writes nothing.
    for (const auto& kv : *meta) {
      const size_t eq = kv.find('=');
      RIM_CHECK(eq != std::string::npos && eq > 0) << "--meta '" << kv << "': expected KEY=VALUE";
      const std::string key = kv.substr(0, eq), value = kv.substr(eq + 1);
      CheckPackMeta(key, value, f.metadata, *in);
      f.metadata[key] = value;
    }
    weights::TensorMap t;
    for (const auto& [k, v] : f.tensors.items()) {
      // NaN or inf weights are refused, not shipped (the loaders refuse them too, later).
      RIM_CHECK(!v.is_floating_point() || at::isfinite(v).all().item<bool>())
          << "rim pack: " << *in << ": tensor " << k << " holds NaN or inf values; nothing written";
      const bool convert = *half && v.scalar_type() == at::kFloat;
      if (convert) {
        const at::Tensor h = v.to(at::kHalf);
        RIM_CHECK(at::isfinite(h).all().item<bool>())
            << *in << ": tensor " << k << " overflows float16";
        t.Set(k, h);
      } else {
        t.Set(k, v.clone());
      }
    }
    weights::WriteSafetensors(*out, t, f.metadata);
    std::cout << *in << " -> " << *out << " (" << t.size() << " tensors"
              << (*half ? ", float16" : "") << ", " << FileSize(*out) << " bytes)\n";
  });
  RequireFiniteFloats(app);  // no inf or NaN in any float option (data/core/cli_checks.h)
}

}  // namespace rim
