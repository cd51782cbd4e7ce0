// Options plumbing of the training subcommands (train/commands.cc, train/teacher_commands.cc):
// a JSON config file whose keys are option names, applied first, then the flags given explicitly
// on the command line, which win over the file.
#pragma once

#include <CLI/CLI.hpp>
#include <cstdio>
#include <cmath>
#include <cstdint>
#include <functional>
#include <limits>
#include <memory>
#include <nlohmann/json.hpp>
#include <set>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include "data/core/check.h"
#include "data/core/fs.h"
#include "data/core/lock.h"
#include "data/core/run_manifest.h"
#include "train/retriever.h"

namespace rim::train {

// A config value the field cannot take (ApplyJsonConfig adds the file to the message).
class ConfigValueError : public Error {
 public:
  explicit ConfigValueError(const std::string& what) : Error(what) {}
};

// Sets `value` from j[key] when the key is present. Integers must be JSON integers within the
// field's range ("batch": 4294967304 used to wrap to 8, 8.7 to truncate to 8), booleans JSON
// booleans, numbers finite; the error names the key (ApplyJsonConfig adds the file).
template <typename T>
void FromJson(const nlohmann::json& j, const char* key, T& value) {
  if (!j.contains(key)) return;
  const nlohmann::json& v = j.at(key);
  auto fail = [&](const std::string& what) {
    throw ConfigValueError("\"" + std::string(key) + "\" " + what + ", got " + v.dump());
  };
  if constexpr (std::is_same_v<T, bool>) {
    if (!v.is_boolean()) fail("must be true or false");
    value = v.get<bool>();
  } else if constexpr (std::is_integral_v<T>) {
    if (!v.is_number_integer()) fail("must be a whole number");
    const bool fits =
        v.is_number_unsigned()
            ? v.get<uint64_t>() <= static_cast<uint64_t>(std::numeric_limits<T>::max())
            : v.get<int64_t>() >= static_cast<int64_t>(std::numeric_limits<T>::min()) &&
                  (std::is_unsigned_v<T> ||
                   v.get<int64_t>() <= static_cast<int64_t>(std::numeric_limits<T>::max()));
    if (!fits) {
      fail("is out of range (" + std::to_string(std::numeric_limits<T>::min()) + " to " +
           std::to_string(std::numeric_limits<T>::max()) + ")");
    }
    value = v.is_number_unsigned() ? static_cast<T>(v.get<uint64_t>())
                                   : static_cast<T>(v.get<int64_t>());
  } else if constexpr (std::is_floating_point_v<T>) {
    if (!v.is_number()) fail("must be a number");
    value = v.get<T>();
    if (!std::isfinite(value)) fail("must be finite");
  } else {
    value = v.get<T>();
  }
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

// The options every trainer shares that change its result, for the run manifest (run.json):
// config key names; "size" for the square input side. Checkpoint and validation cadence, the
// device and progress are left out (a resume may change them); max_steps only counts under a
// linear schedule (the learning rate of every step depends on the total).
inline nlohmann::json TrainOptionsRequest(const TrainOptions& o) {
  nlohmann::json j = {{"lr", o.lr},
                      {"weight_decay", o.weight_decay},
                      {"batch", o.batch},
                      {"epochs", o.epochs},
                      {"accumulate", o.accumulate},
                      {"linear_schedule", o.linear_schedule},
                      {"seed", o.seed},
                      {"size", o.height},
                      {"freeze", o.freeze.kind},
                      {"freeze_blocks", o.freeze.blocks},
                      {"precision", o.precision}};
  if (o.linear_schedule) {
    j["end_factor"] = o.end_factor;
    j["max_steps"] = o.max_steps;
  }
  return j;
}

// Before a training run writes into `out`: locks the folder for the run's lifetime (the returned
// lock) and checks its run manifest — a resume must ask for what started the run (another option
// or input is refused naming it; `overwrite` removes the earlier run's `outputs` and starts
// over). Only the writing process (`writer`: rank 0 of a data-parallel group) does either.
inline OutputLock StartRun(const std::string& out, const std::string& command,
                           const nlohmann::json& options, const nlohmann::json& inputs,
                           bool overwrite, const std::vector<std::string>& outputs,
                           bool writer = true) {
  if (!writer) return {};
  OutputLock lock = OutputLock::Folder(out, command);
  if (PrepareRun(out, {command, options, inputs}, overwrite, outputs) == RunStart::kOverwritten) {
    std::fprintf(stderr, "%s: --overwrite: the earlier run's outputs in '%s' were removed\n",
                 command.c_str(), out.c_str());
  }
  return lock;
}

// Fingerprints of a list of inputs (several --db folders), in order.
inline nlohmann::json InputFingerprints(const std::vector<std::string>& paths) {
  nlohmann::json j = nlohmann::json::array();
  for (const std::string& p : paths) j.push_back(InputFingerprint(p));
  return j;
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
  RIM_CHECK(j.is_object())
      << path
      << ": a JSON config is an object of option names and values ({\"lr\": 1e-4, ...}), got "
      << j.type_name();
  for (auto it = j.begin(); it != j.end(); ++it) {
    if (known.count(it.key())) continue;
    std::string keys;
    for (const auto& k : known) keys += (keys.empty() ? "" : ", ") + k;
    RIM_FAIL() << path << ": unknown option '" << it.key()
               << "': this command does not read it (it reads: " << keys << ")";
  }
  try {
    apply(j);
  } catch (const ConfigValueError& e) {
    RIM_FAIL() << path << ": " << e.what();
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
