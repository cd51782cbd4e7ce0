// The run manifest (issue 17): the exact request of a resumable command — the command, the options
// that change its result, fingerprints of its inputs and the code version — written as run.json
// in the output folder when the run starts. A later run into the same folder is a resume only
// when it asks for the same thing: one whose request differs (another --lr, --seed, --size, other
// --db contents) is refused with a message naming each difference, instead of continuing the old
// checkpoint into a hybrid; `--overwrite` removes the old run's outputs and starts over.
//
//   OutputLock lock = OutputLock::Folder(out, "rim train stage1");  // data/core/lock.h
//   PrepareRun(out, {"rim train stage1", options, inputs}, overwrite, {"last.safetensors", ...});
//
// Inputs are compared by content (bytes + hash), not by path: the same files given by another
// path still resume. A different code version only warns (a rebuild must not strand a run).
#pragma once

#include <nlohmann/json.hpp>
#include <string>
#include <vector>

namespace rim {

struct RunRequest {
  std::string command;     // "rim train stage1"
  nlohmann::json options;  // option name -> value, only those that change the result
  nlohmann::json inputs;   // input name (its flag) -> fingerprint (FileFingerprint /
                           // DatabaseFingerprint), or a list
};

enum class RunStart {
  kFresh,        // nothing of an earlier run in the folder
  kResume,       // run.json records this very request
  kOverwritten,  // --overwrite removed an earlier run's outputs
};

constexpr const char* kRunManifestName = "run.json";

// Compares `request` with <dir>/run.json and writes it when the run may go on (the folder must
// exist; take the folder's OutputLock first). `outputs` are the file names (relative to `dir`)
// the run writes; they tell an earlier run without run.json, and --overwrite removes them.
// Throws rim::Error naming the folder and every difference when the request differs and
// `overwrite` is false, unless the earlier run left none of `outputs` but logs (`*.jsonl`): it
// failed before its first checkpoint, its logs are removed and the request starts fresh.
// Without `overwrite` it also refuses an earlier run's outputs without a run.json (deleted: the
// checkpoint's request is unknown) and a run.json edited by hand (run.json records the hash of
// its request, "request_hash", and a request that no longer matches it is refused).
RunStart PrepareRun(const std::string& dir, const RunRequest& request, bool overwrite,
                    const std::vector<std::string>& outputs);

// {"path", "bytes", "hash"}: the file's size and a 64-bit hash of its contents (FNV-1a over
// 8-byte words, 16 hex digits). Throws naming the file when it cannot be read.
nlohmann::json FileFingerprint(const std::string& path);
// A reference database or query folder: the fingerprints of the manifest files in it that exist
// among `files` (views.csv, area.json, queries.csv), {"path", "files": {name: fingerprint}}.
nlohmann::json FolderFingerprint(const std::string& dir, const std::vector<std::string>& files);
// An input that is a database folder or a CSV file: FolderFingerprint(views.csv, area.json,
// queries.csv) for a folder, FileFingerprint otherwise; null for an empty path (not given).
nlohmann::json InputFingerprint(const std::string& path);

// 64-bit hash of bytes as above, as 16 hex digits.
std::string HashBytes(const std::string& bytes);

// "rim <version> (<git revision at configure time>)".
std::string CodeVersion();

}  // namespace rim
