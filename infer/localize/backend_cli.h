// The local-feature backend option group of rim index, localize, calibrate, eval and
// eval-matching: each flag, its help and its checks defined once (issue 33, item 5). A command
// adds the group once, all of it or the flags it uses.
#pragma once

#include <CLI/App.hpp>

#include <string>
#include <vector>

#include "data/core/global_options.h"
#include "infer/localize/features.h"

namespace rim::localize {

// What the backend group sets: the backend's options, the database and the index folders.
struct BackendArgs {
  BackendOptions backend;
  std::string db;
  std::string index;
};

// Adds the group's flags to `c`: every one (`only` empty), or those named in `only` (e.g.
// {"--retriever", "--size"}; a name the group does not have is a programming error).
void AddBackendOptions(CLI::App* c, BackendArgs& s, const std::vector<std::string>& only = {});

// Refuses backend options that none of `kinds` reads, and backends whose weights would silently
// be random: rim needs --rim-model or an explicit --rim-preset; separate needs --detector and
// --descriptor or an explicit --separate-preset (the presets where `c` offers them). Flags `c`
// does not have count as not given.
void CheckBackendFlags(const CLI::App* c, const std::vector<LocalMethod>& kinds,
                       const std::string& command);

// Numbers a run would otherwise take silently (issue 17): --size a positive multiple of 14,
// --keypoints at least 1, --refine-px in [0, kMaxRefinePx].
void CheckBackendNumbers(const BackendOptions& b, const std::string& command);

// After the checks: the square input (width = height, --size), the device of --device and the
// default index folder (<db>/index-<backend>) when a database is given without --index.
void FinalizeBackend(BackendArgs& s, const GlobalOptions& g);

}  // namespace rim::localize
