// Options plumbing of the training subcommands (train/commands.cc, train/teacher_commands.cc):
// a JSON config file whose keys are option names, applied first, then the flags given explicitly
// on the command line, which win over the file.
#pragma once

#include <CLI/CLI.hpp>
#include <functional>
#include <memory>
#include <nlohmann/json.hpp>
#include <set>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include "data/core/check.h"
#include "data/core/fs.h"
#include "train/retriever.h"

namespace rim::train {

// Sets `value` from j[key] when the key is present.
template <typename T>
void FromJson(const nlohmann::json& j, const char* key, T& value) {
  if (j.contains(key)) value = j.at(key).get<T>();
}

// The fields every trainer's options share (TrainOptions), keys = field names ("freeze" and
// "freeze_blocks" set freeze.kind and freeze.blocks). A command whose `known` keys (below) leave
// some of them out never meets them here.
inline void TrainOptionsFromJson(const nlohmann::json& j, TrainOptions& o) {
  FromJson(j, "lr", o.lr);
  FromJson(j, "weight_decay", o.weight_decay);
  FromJson(j, "batch", o.batch);
  FromJson(j, "epochs", o.epochs);
  FromJson(j, "accumulate", o.accumulate);
  FromJson(j, "linear_schedule", o.linear_schedule);
  FromJson(j, "end_factor", o.end_factor);
  FromJson(j, "seed", o.seed);
  FromJson(j, "height", o.height);
  FromJson(j, "width", o.width);
  FromJson(j, "freeze", o.freeze.kind);
  FromJson(j, "freeze_blocks", o.freeze.blocks);
  FromJson(j, "cache_tokens", o.cache_tokens);
  FromJson(j, "checkpoint_every", o.checkpoint_every);
  FromJson(j, "validate_every", o.validate_every);
  FromJson(j, "max_steps", o.max_steps);
  FromJson(j, "precision", o.precision);
}

// Reads the JSON config at `path` (nothing when the path is empty) and hands it to
// `apply(const nlohmann::json&)`, which sets the options with FromJson. A malformed file, a key
// not in `known` and a value of the wrong type fail, naming the path.
template <typename Apply>
void ApplyJsonConfig(const std::string& path, const std::set<std::string>& known, Apply&& apply) {
  if (path.empty()) return;
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(ReadFileToString(path));
  } catch (const nlohmann::json::exception& e) {
    RIM_FAIL() << path << ": malformed JSON config: " << e.what();
  }
  for (auto it = j.begin(); it != j.end(); ++it) {
    if (known.count(it.key())) continue;
    std::string keys;
    for (const auto& k : known) keys += (keys.empty() ? "" : ", ") + k;
    RIM_FAIL() << path << ": unknown option '" << it.key() << "': this command does not read it (it reads: " << keys
               << ")";
  }
  try {
    apply(j);
  } catch (const nlohmann::json::exception& e) {
    RIM_FAIL() << path << ": wrong value type: " << e.what();
  }
}

// Sets one field of the options when its flag was given; run after the config file.
template <typename Options>
using OptionOverride = std::function<void(Options&)>;

// Adds the flag `name` of type T to `c` and, to `overrides`, what sets `field(options)` to the
// flag's value when the flag is given explicitly.
template <typename T, typename Options, typename Field>
void Flag(CLI::App* c, std::vector<OptionOverride<Options>>& overrides, const char* name,
          Field field, const char* help) {
  static_assert(std::is_same_v<std::invoke_result_t<Field, Options&>, T&>,
                "the flag's type is the field's");
  auto value = std::make_shared<T>();
  auto* opt = c->add_option(name, *value, help);
  overrides.push_back([opt, value, field](Options& o) {
    if (opt->count() > 0) field(o) = *value;
  });
}

}  // namespace rim::train
