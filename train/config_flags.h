// Options plumbing of the training subcommands (train/commands.cc, train/teacher_commands.cc).
// Each option is registered once in an OptionSet (as COLMAP's option manager does) under one
// name, which is its JSON config key and, dashed, its command-line flag; with its help and how the
// run manifest records it. From that one registration come the flag, the config key, the
// unknown-key error, "a flag given explicitly beats the file" and the manifest's request.
#pragma once

#include <CLI/CLI.hpp>
#include <algorithm>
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

// The options of one command, each registered once under one name, as COLMAP's option manager
// binds a name to a field: `s.Add("weight_decay", &TrainOptions::weight_decay, "AdamW weight
// decay")` gives the JSON config key "weight_decay", the flag --weight-decay (the name with '-'
// for '_'), the unknown-key error, "a flag given beats the file" and the run manifest's entry
// (under the name). The field is a member pointer of `Options` or of a base of it (so one function
// registers the fields every trainer shares, AddTrainOptions in train/commands.cc), or two for a
// field of a member (`&TrainOptions::freeze, &FreezePolicy::blocks`). Without a help text an
// option is a config key only. Modifiers apply to the option added last: Alias / KeyAlias keep an
// earlier spelling of the flag or the key accepted, NotRecorded / RecordAs / RecordIf say how the
// manifest records it.
template <typename Options>
class OptionSet {
 public:
  // A value option: the key `name` and the flag --name set the field.
  template <typename C, typename T>
  OptionSet& Add(const std::string& name, T C::*field, const char* help = nullptr) {
    return AddValue<T>(name, Member(field), help);
  }
  template <typename C, typename S, typename T>
  OptionSet& Add(const std::string& name, S C::*part, T S::*field, const char* help = nullptr) {
    return AddValue<T>(name, Member(part, field), help);
  }

  // A choice: the key and the flag take one of `names` (refused otherwise, naming the choices);
  // the manifest records the name.
  template <typename C, typename E>
  OptionSet& AddEnum(const std::string& name, E C::*field, Choices<E> names, const char* help) {
    return AddChoice<E>(name, Member(field), std::move(names), help);
  }
  template <typename C, typename S, typename E>
  OptionSet& AddEnum(const std::string& name, S C::*part, E S::*field, Choices<E> names,
                     const char* help) {
    return AddChoice<E>(name, Member(part, field), std::move(names), help);
  }

  // A boolean option that is on by default and whose flag turns it off: the key sets it either
  // way, the flag --no-name given sets it false ("cache_tokens", --no-cache-tokens).
  template <typename C>
  OptionSet& AddSwitchOff(const std::string& name, bool C::*field, const char* help) {
    std::function<bool&(Options&)> get = Member(field);
    Entry e = ValueEntry<bool>(name, get);
    e.flag = "--no-" + Dashed(name);
    e.help = help;
    e.add_flag = [get](CLI::App* c, const std::string& flags, const std::string& h) -> Override {
      CLI::Option* opt = c->add_flag(flags, h);
      return [opt, get](Options& o) {
        if (opt->count() > 0) get(o) = false;
      };
    };
    return Insert(std::move(e));
  }

  // ---- modifiers of the option added last ----

  // An earlier spelling of its flag, still accepted ("--keypoints" for --num-keypoints).
  OptionSet& Alias(const std::string& flag) {
    RIM_CHECK(!Last().flag.empty()) << "OptionSet::Alias: '" << Last().name << "' has no flag";
    Last().flag_aliases.push_back(flag);
    return *this;
  }
  // An earlier config key, still read ("height" for "size"); a file giving both is refused.
  OptionSet& KeyAlias(const std::string& key) {
    RIM_CHECK(!index_.count(key)) << "OptionSet: option '" << key << "' registered twice";
    index_[key] = entries_.size() - 1;
    Last().key_aliases.push_back(key);
    return *this;
  }
  // A CLI11 check of its flag's text (SeedRange for a seed; the file's value is FromJson's).
  OptionSet& Check(CLI::Validator check) {
    RIM_CHECK(!Last().flag.empty()) << "OptionSet::Check: '" << Last().name << "' has no flag";
    Last().checks.push_back(std::move(check));
    return *this;
  }
  // Not in the manifest's request (cadence, progress: a resume may change it).
  OptionSet& NotRecorded() {
    Last().recorded = false;
    return *this;
  }
  // Recorded under `request_name` (the name earlier manifests use).
  OptionSet& RecordAs(const std::string& request_name) {
    Last().record_as = request_name;
    return *this;
  }
  // Recorded only when `when` holds (max_steps counts only under a linear schedule).
  OptionSet& RecordIf(std::function<bool(const Options&)> when) {
    Last().record_if = std::move(when);
    return *this;
  }

  // Refuses the option `name` in this command: its config key becomes unknown and its flag fails
  // with `why` when given (distillation's --freeze, which the shared group registers). The run
  // manifest still records its fixed value, so runs started earlier resume.
  OptionSet& Refuse(const std::string& name, std::string why) {
    RIM_CHECK(index_.count(name)) << "OptionSet::Refuse: no option '" << name << "'";
    entries_[index_.at(name)].refused = std::move(why);
    return *this;
  }

  // Checks a config file's object before it is applied (e.g. "width" must equal "height").
  OptionSet& CheckFile(std::function<void(const std::string& path, const nlohmann::json&)> check) {
    file_checks_.push_back(std::move(check));
    return *this;
  }

  // The config keys this command reads (names and earlier keys), sorted.
  std::set<std::string> Keys() const {
    std::set<std::string> keys;
    for (const Entry& e : entries_) {
      if (!e.refused.empty()) continue;
      keys.insert(e.name);
      keys.insert(e.key_aliases.begin(), e.key_aliases.end());
    }
    return keys;
  }

  // Adds every option's flag to `c` (once per command).
  void AddFlags(CLI::App* c) {
    RIM_CHECK(overrides_.empty()) << "OptionSet::AddFlags: the flags are already added";
    for (const Entry& e : entries_) {
      if (e.flag.empty()) continue;
      std::string flags = e.flag;
      for (const std::string& a : e.flag_aliases) flags += "," + a;
      if (e.refused.empty()) {
        overrides_.push_back(e.add_flag(c, flags, e.help));
        CLI::Option* opt = c->get_option(e.flag);
        for (const CLI::Validator& check : e.checks) opt->check(check);
        continue;
      }
      auto value = std::make_shared<std::string>();
      CLI::Option* opt = c->add_option(flags, *value, "refused: " + e.refused);
      overrides_.push_back([opt, flag = e.flag, why = e.refused, value](Options&) {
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
      if (!e.recorded || (e.record_if && !e.record_if(o))) continue;
      j[e.record_as.empty() ? e.name : e.record_as] = e.to_json(o);
    }
    return j;
  }

 private:
  using Override = std::function<void(Options&)>;
  struct Entry {
    std::string name;
    std::string flag;  // "--" + the dashed name ("--no-" for a switch-off); empty: a key only
    std::string help;
    std::vector<std::string> flag_aliases, key_aliases;
    std::vector<CLI::Validator> checks;  // of the flag's text
    bool recorded = true;   // in the manifest's request (false: cadence, device, progress)
    std::string record_as;  // the request's name when it is not the option's
    std::function<bool(const Options&)> record_if;
    // Sets the field from the file's value under `key` (the name or an earlier key).
    std::function<void(const nlohmann::json&, const std::string& key, Options&)> from_json;
    std::function<nlohmann::json(const Options&)> to_json;
    std::function<Override(CLI::App*, const std::string& flags, const std::string& help)> add_flag;
    std::string refused;  // why this command refuses the option (empty: it reads it)
  };

  static std::string Dashed(std::string name) {
    std::replace(name.begin(), name.end(), '_', '-');
    return name;
  }

  template <typename C, typename T>
  static std::function<T&(Options&)> Member(T C::*field) {
    static_assert(std::is_base_of_v<C, Options>, "the field is one of the options' (or a base's)");
    return [field](Options& o) -> T& { return static_cast<C&>(o).*field; };
  }
  template <typename C, typename S, typename T>
  static std::function<T&(Options&)> Member(S C::*part, T S::*field) {
    static_assert(std::is_base_of_v<C, Options>, "the field is one of the options' (or a base's)");
    return [part, field](Options& o) -> T& { return (static_cast<C&>(o).*part).*field; };
  }

  Entry& Last() {
    RIM_CHECK(!entries_.empty()) << "OptionSet: a modifier before any option";
    return entries_.back();
  }

  template <typename T>
  OptionSet& AddValue(const std::string& name, std::function<T&(Options&)> get, const char* help) {
    Entry e = ValueEntry<T>(name, get);
    if (help) {
      e.flag = "--" + Dashed(name);
      e.help = help;
    }
    e.add_flag = [get](CLI::App* c, const std::string& flags, const std::string& h) -> Override {
      auto value = std::make_shared<T>();
      CLI::Option* opt = c->add_option(flags, *value, h);
      return [opt, value, get](Options& o) {
        if (opt->count() > 0) get(o) = *value;
      };
    };
    return Insert(std::move(e));
  }

  template <typename E>
  OptionSet& AddChoice(const std::string& name, std::function<E&(Options&)> get, Choices<E> names,
                       const char* help) {
    auto choices = std::make_shared<const Choices<E>>(std::move(names));
    Entry e;
    e.name = name;
    if (help) {
      e.flag = "--" + Dashed(name);
      e.help = help;
    }
    e.from_json = [get, choices](const nlohmann::json& j, const std::string& key, Options& o) {
      if (!j.contains(key)) return;
      std::string choice;
      FromJson(j, key.c_str(), choice);
      for (const auto& [n, value] : *choices) {
        if (n == choice) {
          get(o) = value;
          return;
        }
      }
      throw ConfigValueError("\"" + key + "\" must be one of " + ChoiceList(*choices) + ", got \"" +
                             choice + "\"");
    };
    e.to_json = [name, get, choices](const Options& o) {
      return nlohmann::json(ChoiceName(*choices, get(const_cast<Options&>(o)), name.c_str()));
    };
    e.add_flag = [get, choices](CLI::App* c, const std::string& flags,
                                const std::string& h) -> Override {
      auto value = std::make_shared<std::string>();
      std::vector<std::string> allowed;
      for (const auto& [n, v] : *choices) allowed.push_back(n);
      CLI::Option* opt = c->add_option(flags, *value, h)->check(CLI::IsMember(allowed));
      return [opt, value, get, choices](Options& o) {
        if (opt->count() > 0) get(o) = ChoiceValue(*choices, *value, opt->get_name());
      };
    };
    return Insert(std::move(e));
  }

  // An entry whose config value and manifest value are the field's own (FromJson, json(value)).
  template <typename T>
  static Entry ValueEntry(const std::string& name, std::function<T&(Options&)> get) {
    Entry e;
    e.name = name;
    e.from_json = [get](const nlohmann::json& j, const std::string& key, Options& o) {
      FromJson(j, key.c_str(), get(o));
    };
    e.to_json = [get](const Options& o) { return nlohmann::json(get(const_cast<Options&>(o))); };
    return e;
  }

  OptionSet& Insert(Entry e) {
    RIM_CHECK(!index_.count(e.name)) << "OptionSet: option '" << e.name << "' registered twice";
    index_[e.name] = entries_.size();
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
        if (!e.refused.empty()) continue;
        std::string key = e.name;
        for (const std::string& a : e.key_aliases) {
          if (!j.contains(a)) continue;
          RIM_CHECK(!j.contains(key))
              << path << ": \"" << key << "\" and \"" << a << "\" name the same option; give one";
          key = a;
        }
        e.from_json(j, key, o);
      }
    } catch (const ConfigValueError& e) {
      RIM_FAIL() << path << ": " << e.what();
    } catch (const nlohmann::json::exception& e) {
      RIM_FAIL() << path << ": wrong value type: " << e.what();
    }
  }

  std::vector<Entry> entries_;
  std::map<std::string, size_t> index_;  // names and earlier keys -> entries_
  std::vector<std::function<void(const std::string&, const nlohmann::json&)>> file_checks_;
  std::vector<Override> overrides_;
};

}  // namespace rim::train
