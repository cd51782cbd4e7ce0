// Options plumbing of the training subcommands (train/commands.cc, train/teacher_commands.cc).
// Each option is registered once in an OptionSet (as COLMAP's option manager does): its JSON
// config key, its command-line flag (if any), its help and how the run manifest records it. From
// that one registration come the flag, the config key, the unknown-key error, "a flag given
// explicitly beats the file" and the manifest's request.
#pragma once

#include <CLI/CLI.hpp>
#include <cstdio>
#include <cmath>
#include <cstdint>
#include <exception>
#include <filesystem>
#include <functional>
#include <limits>
#include <map>
#include <memory>
#include <nlohmann/json.hpp>
#include <set>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include "data/core/check.h"
#include "data/core/choices.h"
#include "data/core/fs.h"
#include "data/core/lock.h"
#include "data/core/paths.h"
#include "data/core/run_manifest.h"
#include "train/retriever.h"

namespace rim::train {

// A config value the field cannot take (ApplyJsonConfig adds the file to the message).
class ConfigValueError : public Error {
 public:
  explicit ConfigValueError(const std::string& what) : Error(what) {}
};

// Sets `value` from j[key] when the key is present. Integers must be JSON integers within the
// field's range ("batch": 4294967304 or 8.7 are refused, not wrapped or truncated to 8), booleans
// JSON booleans, numbers finite; the error names the key (ApplyJsonConfig adds the file).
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

// Held by a training command from StartRun until it returns: when the run fails (an exception
// leaves the command) before any of `checkpoints` exists in `out`, its run.json goes too, so the
// folder holds no record of a run that never started (a killed one is handled by PrepareRun:
// run.json with at most a log starts afresh). `writer`: as StartRun's.
class FailedStartCleanup {
 public:
  FailedStartCleanup(std::string out, std::vector<std::string> checkpoints, bool writer = true)
      : out_(std::move(out)),
        checkpoints_(std::move(checkpoints)),
        writer_(writer),
        exceptions_(std::uncaught_exceptions()) {}
  FailedStartCleanup(const FailedStartCleanup&) = delete;
  FailedStartCleanup& operator=(const FailedStartCleanup&) = delete;
  ~FailedStartCleanup() {
    if (!writer_ || std::uncaught_exceptions() <= exceptions_) return;
    std::error_code ec;
    for (const std::string& f : checkpoints_)
      if (std::filesystem::exists(std::filesystem::path(out_) / f, ec)) return;
    std::filesystem::remove(std::filesystem::path(out_) / kRunManifestName, ec);
  }

 private:
  std::string out_;
  std::vector<std::string> checkpoints_;
  bool writer_;
  int exceptions_;
};

// Before StartRun: the files a run writes into `out` (`outputs` and its run.json) are none of its
// `inputs` (files, or database / query-set folders, whose manifests, images/ and coords/ count),
// none of a database's files, and none of each other (data/core/paths.h).
inline void CheckRunPaths(const std::string& command, const std::string& out,
                          const std::vector<std::string>& outputs,
                          const std::vector<std::string>& inputs) {
  namespace fs = std::filesystem;
  std::vector<std::string> read, trees, written = {out};
  for (const std::string& p : inputs) {
    if (p.empty()) continue;
    std::error_code ec;
    if (fs::is_directory(p, ec)) {
      const auto d = DatabaseInputs(p, &trees);
      read.insert(read.end(), d.begin(), d.end());
    } else {
      read.push_back(p);
    }
  }
  for (const std::string& f : outputs) written.push_back((fs::path(out) / f).string());
  written.push_back((fs::path(out) / kRunManifestName).string());
  CheckOutputsAgainstInputs(command, read, written, trees);
  CheckOutputsAreNotDatabaseFiles(command, written);
}

// Fingerprints of a list of inputs (several --db folders), in order.
inline nlohmann::json InputFingerprints(const std::vector<std::string>& paths) {
  nlohmann::json j = nlohmann::json::array();
  for (const std::string& p : paths) j.push_back(InputFingerprint(p));
  return j;
}

// The options of one command, each registered once. `Options` is the command's options struct;
// an accessor `[](Base& o) -> T& { return o.field; }` may take a base of it, so one function can
// register the fields every trainer shares (AddTrainOptions in train/commands.cc).
template <typename Options>
class OptionSet {
 public:
  // How an option reaches the command line and the run manifest (run.json: what a resumed run
  // must ask for again).
  struct Spec {
    Spec() = default;
    Spec(const char* flag_, const char* help_ = "", bool recorded_ = true,
         const char* record_as_ = "", std::function<bool(const Options&)> record_if_ = {})
        : flag(flag_),
          help(help_),
          recorded(recorded_),
          record_as(record_as_),
          record_if(std::move(record_if_)) {}
    const char* flag = nullptr;  // e.g. "--lr"; null: a config key only
    const char* help = "";
    bool recorded = true;        // in the manifest's request (false: cadence, device, progress)
    const char* record_as = "";  // the request's name when it differs from the key ("size")
    // Recorded only when this holds (e.g. max_steps counts only under a linear schedule).
    std::function<bool(const Options&)> record_if;
  };

  // A value option: the JSON key `key` and, with spec.flag, the flag `spec.flag` set the field.
  template <typename T, typename Get>
  OptionSet& Add(const std::string& key, Get get, Spec spec) {
    static_assert(std::is_same_v<std::invoke_result_t<Get, Options&>, T&>,
                  "the option's type is the field's");
    std::function<T&(Options&)> field = get;
    Entry e = ValueEntry<T>(key, field, std::move(spec));
    e.add_flag = [field](CLI::App* c, const Spec& s) -> Override {
      auto value = std::make_shared<T>();
      CLI::Option* opt = c->add_option(s.flag, *value, s.help);
      return [opt, value, field](Options& o) {
        if (opt->count() > 0) field(o) = *value;
      };
    };
    return Insert(std::move(e));
  }

  // A choice: the key and the flag take one of `names` (refused otherwise, naming the choices);
  // the manifest records the name.
  template <typename E, typename Get>
  OptionSet& AddEnum(const std::string& key, Get get, Choices<E> names, Spec spec) {
    std::function<E&(Options&)> field = get;
    auto choices = std::make_shared<const Choices<E>>(std::move(names));
    Entry e = NewEntry(key, std::move(spec));
    e.from_json = [key, field, choices](const nlohmann::json& j, Options& o) {
      if (!j.contains(key)) return;
      std::string name;
      FromJson(j, key.c_str(), name);
      for (const auto& [n, value] : *choices) {
        if (n == name) {
          field(o) = value;
          return;
        }
      }
      throw ConfigValueError("\"" + key + "\" must be one of " + ChoiceList(*choices) + ", got \"" +
                             name + "\"");
    };
    e.to_json = [key, field, choices](const Options& o) {
      return nlohmann::json(ChoiceName(*choices, field(const_cast<Options&>(o)), key.c_str()));
    };
    e.add_flag = [field, choices](CLI::App* c, const Spec& s) -> Override {
      auto value = std::make_shared<std::string>();
      std::vector<std::string> allowed;
      for (const auto& [n, v] : *choices) allowed.push_back(n);
      CLI::Option* opt = c->add_option(s.flag, *value, s.help)->check(CLI::IsMember(allowed));
      return [opt, value, field, choices](Options& o) {
        if (opt->count() > 0) field(o) = ChoiceValue(*choices, *value, opt->get_name());
      };
    };
    return Insert(std::move(e));
  }

  // A boolean option whose flag turns it off ("cache_tokens" and --no-cache): the key sets it
  // either way, the flag given sets it false.
  template <typename Get>
  OptionSet& AddSwitchOff(const std::string& key, Get get, Spec spec) {
    std::function<bool&(Options&)> field = get;
    Entry e = ValueEntry<bool>(key, field, std::move(spec));
    e.add_flag = [field](CLI::App* c, const Spec& s) -> Override {
      CLI::Option* opt = c->add_flag(s.flag, s.help);
      return [opt, field](Options& o) {
        if (opt->count() > 0) field(o) = false;
      };
    };
    return Insert(std::move(e));
  }

  // Refuses the option `key` in this command: its config key becomes unknown and its flag fails
  // with `why` when given (distillation's --freeze, which the shared group registers). The run
  // manifest still records its fixed value, so runs started earlier resume.
  OptionSet& Refuse(const std::string& key, std::string why) {
    RIM_CHECK(index_.count(key)) << "OptionSet::Refuse: no option '" << key << "'";
    entries_[index_.at(key)].refused = std::move(why);
    return *this;
  }

  // Checks a config file's object before it is applied (e.g. "width" must equal "height").
  OptionSet& CheckFile(std::function<void(const std::string& path, const nlohmann::json&)> check) {
    file_checks_.push_back(std::move(check));
    return *this;
  }

  // The config keys this command reads, sorted.
  std::set<std::string> Keys() const {
    std::set<std::string> keys;
    for (const Entry& e : entries_) {
      if (e.refused.empty()) keys.insert(e.key);
    }
    return keys;
  }

  // Adds every option's flag to `c` (once per command).
  void AddFlags(CLI::App* c) {
    RIM_CHECK(overrides_.empty()) << "OptionSet::AddFlags: the flags are already added";
    for (const Entry& e : entries_) {
      if (!e.spec.flag) continue;
      if (e.refused.empty()) {
        overrides_.push_back(e.add_flag(c, e.spec));
        continue;
      }
      auto value = std::make_shared<std::string>();
      CLI::Option* opt = c->add_option(e.spec.flag, *value, "refused: " + e.refused);
      overrides_.push_back(
          [opt, flag = std::string(e.spec.flag), why = e.refused, value](Options&) {
            RIM_CHECK(opt->count() == 0) << flag << " does not apply: " << why;
          });
    }
  }

  // The config file at `path` (none when empty), then the flags given explicitly. A malformed
  // file, a key this command does not read and a value of the wrong type fail, naming the path.
  void Resolve(const std::string& path, Options& o) const {
    if (!path.empty()) ApplyFile(path, o);
    for (const Override& f : overrides_) f(o);
  }

  // What the run manifest records: every recorded option under its request name.
  nlohmann::json Request(const Options& o) const {
    nlohmann::json j = nlohmann::json::object();
    for (const Entry& e : entries_) {
      if (!e.spec.recorded || (e.spec.record_if && !e.spec.record_if(o))) continue;
      j[*e.spec.record_as ? std::string(e.spec.record_as) : e.key] = e.to_json(o);
    }
    return j;
  }

 private:
  using Override = std::function<void(Options&)>;
  struct Entry {
    std::string key;
    Spec spec;
    std::function<void(const nlohmann::json&, Options&)> from_json;
    std::function<nlohmann::json(const Options&)> to_json;
    std::function<Override(CLI::App*, const Spec&)> add_flag;
    std::string refused;  // why this command refuses the option (empty: it reads it)
  };

  static Entry NewEntry(const std::string& key, Spec spec) {
    Entry e;
    e.key = key;
    e.spec = std::move(spec);
    return e;
  }

  // An entry whose config value and manifest value are the field's own (FromJson, json(value)).
  template <typename T>
  static Entry ValueEntry(const std::string& key, std::function<T&(Options&)> field, Spec spec) {
    Entry e = NewEntry(key, std::move(spec));
    e.from_json = [key, field](const nlohmann::json& j, Options& o) {
      FromJson(j, key.c_str(), field(o));
    };
    e.to_json = [field](const Options& o) {
      return nlohmann::json(field(const_cast<Options&>(o)));
    };
    return e;
  }

  OptionSet& Insert(Entry e) {
    RIM_CHECK(!index_.count(e.key)) << "OptionSet: option '" << e.key << "' registered twice";
    index_[e.key] = entries_.size();
    entries_.push_back(std::move(e));
    return *this;
  }

  void ApplyFile(const std::string& path, Options& o) const {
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
    const std::set<std::string> known = Keys();
    for (auto it = j.begin(); it != j.end(); ++it) {
      if (known.count(it.key())) continue;
      std::string keys;
      for (const auto& k : known) keys += (keys.empty() ? "" : ", ") + k;
      RIM_FAIL() << path << ": unknown option '" << it.key()
                 << "': this command does not read it (it reads: " << keys << ")";
    }
    for (const auto& check : file_checks_) check(path, j);
    try {
      for (const Entry& e : entries_) {
        if (e.refused.empty()) e.from_json(j, o);
      }
    } catch (const ConfigValueError& e) {
      RIM_FAIL() << path << ": " << e.what();
    } catch (const nlohmann::json::exception& e) {
      RIM_FAIL() << path << ": wrong value type: " << e.what();
    }
  }

  std::vector<Entry> entries_;
  std::map<std::string, size_t> index_;
  std::vector<std::function<void(const std::string&, const nlohmann::json&)>> file_checks_;
  std::vector<Override> overrides_;
};

}  // namespace rim::train
