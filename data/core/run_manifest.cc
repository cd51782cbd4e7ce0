#include "data/core/run_manifest.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <set>

#include "data/core/check.h"
#include "data/core/fs.h"

#ifndef RIM_VERSION_STR
#define RIM_VERSION_STR "unknown"
#endif
#ifndef RIM_GIT_REVISION_STR
#define RIM_GIT_REVISION_STR "unknown"
#endif

namespace rim {
namespace fs = std::filesystem;

namespace {

class Hasher {
 public:
  void Add(const char* p, size_t n) {
    // Whole 8-byte words first (the tail of a chunk is carried into the next one).
    while (n > 0) {
      const size_t take = std::min(n, sizeof(word_) - fill_);
      std::memcpy(reinterpret_cast<char*>(&word_) + fill_, p, take);
      fill_ += take;
      p += take;
      n -= take;
      if (fill_ == sizeof(word_)) Mix();
    }
  }
  std::string Hex() {
    if (fill_ > 0) {
      std::memset(reinterpret_cast<char*>(&word_) + fill_, 0, sizeof(word_) - fill_);
      Mix();
    }
    char buf[17];
    std::snprintf(buf, sizeof(buf), "%016llx", static_cast<unsigned long long>(h_ ^ total_));
    return buf;
  }

 private:
  void Mix() {
    h_ ^= word_;
    h_ *= 1099511628211ull;
    h_ ^= h_ >> 29;
    total_ += fill_;
    word_ = 0;
    fill_ = 0;
  }
  uint64_t h_ = 0xcbf29ce484222325ull, word_ = 0, total_ = 0;
  size_t fill_ = 0;
};

// "/inputs/--db/0/files/views.csv/hash" -> "--db[0] views.csv"; "/options/lr" -> "lr".
std::vector<std::string> Split(const std::string& pointer) {
  std::vector<std::string> parts;
  size_t b = 1;
  while (b <= pointer.size()) {
    const size_t e = pointer.find('/', b);
    parts.push_back(pointer.substr(b, e == std::string::npos ? std::string::npos : e - b));
    if (e == std::string::npos) break;
    b = e + 1;
  }
  for (std::string& p : parts) {  // JSON pointer escapes
    for (size_t at; (at = p.find("~1")) != std::string::npos;) p.replace(at, 2, "/");
    for (size_t at; (at = p.find("~0")) != std::string::npos;) p.replace(at, 2, "~");
  }
  return parts;
}

bool IsIndex(const std::string& s) {
  return !s.empty() && s.find_first_not_of("0123456789") == std::string::npos;
}

std::string Show(const nlohmann::json& j) {
  return j.is_null() ? std::string("(not set)") : j.dump();
}

// Every difference between two requests, in words.
std::vector<std::string> Differences(const nlohmann::json& before, const nlohmann::json& now) {
  std::vector<std::string> out;
  if (before.value("command", "") != now.value("command", "")) {
    out.push_back("command: " + before.value("command", std::string("?")) + " before, " +
                  now.value("command", std::string("?")) + " now");
  }
  // Options: value by value.
  const nlohmann::json ob = before.value("options", nlohmann::json::object()).flatten(),
                       on = now.value("options", nlohmann::json::object()).flatten();
  std::set<std::string> keys;
  for (auto it = ob.begin(); it != ob.end(); ++it) keys.insert(it.key());
  for (auto it = on.begin(); it != on.end(); ++it) keys.insert(it.key());
  for (const std::string& k : keys) {
    const nlohmann::json a = ob.contains(k) ? ob.at(k) : nlohmann::json(),
                         b = on.contains(k) ? on.at(k) : nlohmann::json();
    if (a == b) continue;
    std::string name;
    for (const std::string& p : Split(k)) name += (name.empty() ? "" : ".") + p;
    out.push_back("option " + name + ": " + Show(a) + " before, " + Show(b) + " now");
  }
  // Inputs: one line per file whose size or hash differ (paths may differ: same content resumes).
  const nlohmann::json ib = before.value("inputs", nlohmann::json::object()).flatten(),
                       in = now.value("inputs", nlohmann::json::object()).flatten();
  auto parent = [](const std::string& k) { return k.substr(0, k.rfind('/')); };
  auto leaf = [](const std::string& k) { return k.substr(k.rfind('/') + 1); };
  // The path recorded at the file's level or at the folder above it ("" when absent).
  auto path_of = [&](const nlohmann::json& side, std::string k) {
    while (!k.empty()) {
      const auto it = side.find(k + "/path");
      if (it != side.end() && it->is_string()) return it->get<std::string>();
      k = parent(k);
    }
    return std::string();
  };
  std::set<std::string> changed;  // file keys
  for (const auto* side : {&ib, &in}) {
    const nlohmann::json& other = side == &ib ? in : ib;
    for (auto it = side->begin(); it != side->end(); ++it) {
      if (leaf(it.key()) == "path") continue;
      if (!other.contains(it.key()) || other.at(it.key()) != *it) changed.insert(parent(it.key()));
    }
  }
  for (const std::string& fk : changed) {
    std::string name;
    for (const std::string& p : Split(fk)) {
      if (p == "files") continue;
      name += IsIndex(p) ? "[" + p + "]" : (name.empty() ? "" : " ") + p;
    }
    const std::string pb = path_of(ib, fk), pn = path_of(in, fk);
    std::string what = "input " + name + ": ";
    if (pb.empty()) {
      what += "'" + pn + "' was not an input before";
    } else if (pn.empty()) {
      what += "'" + pb + "' was an input before, not now";
    } else if (pb == pn) {
      what += "'" + pn + "' changed since the run started";
    } else {
      what += "'" + pn + "' differs from '" + pb + "' the run started with";
    }
    out.push_back(what);
  }
  return out;
}

}  // namespace

std::string HashBytes(const std::string& bytes) {
  Hasher h;
  h.Add(bytes.data(), bytes.size());
  return h.Hex();
}

namespace {

// The hash of what a manifest requests (command, options, inputs; not the code version, which
// may change between a run and its resume), written into run.json beside them.
std::string RequestHash(const nlohmann::json& manifest) {
  const nlohmann::json request = {{"command", manifest.value("command", nlohmann::json())},
                                  {"options", manifest.value("options", nlohmann::json())},
                                  {"inputs", manifest.value("inputs", nlohmann::json())}};
  return HashBytes(request.dump());
}

}  // namespace

nlohmann::json FileFingerprint(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  RIM_CHECK(in.good()) << "cannot open '" << path << "': " << std::strerror(errno);
  Hasher h;
  std::vector<char> buf(1 << 20);
  uint64_t bytes = 0;
  while (in) {
    in.read(buf.data(), static_cast<std::streamsize>(buf.size()));
    const std::streamsize n = in.gcount();
    if (n <= 0) break;
    h.Add(buf.data(), static_cast<size_t>(n));
    bytes += static_cast<uint64_t>(n);
  }
  RIM_CHECK(!in.bad()) << "error while reading '" << path << "'";
  return {{"path", path}, {"bytes", bytes}, {"hash", h.Hex()}};
}

nlohmann::json FolderFingerprint(const std::string& dir, const std::vector<std::string>& files) {
  nlohmann::json j = {{"path", dir}, {"files", nlohmann::json::object()}};
  for (const std::string& f : files) {
    const std::string p = (fs::path(dir) / f).string();
    if (fs::is_regular_file(p)) {
      nlohmann::json fp = FileFingerprint(p);
      fp.erase("path");
      j["files"][f] = fp;
    }
  }
  return j;
}

nlohmann::json InputFingerprint(const std::string& path) {
  if (path.empty()) return nullptr;
  RIM_CHECK(fs::exists(path)) << "'" << path << "' does not exist";
  if (fs::is_directory(path))
    return FolderFingerprint(path, {"views.csv", "area.json", "queries.csv"});
  return FileFingerprint(path);
}

std::string CodeVersion() {
  return std::string("rim ") + RIM_VERSION_STR + " (" + RIM_GIT_REVISION_STR + ")";
}

RunStart PrepareRun(const std::string& dir, const RunRequest& request, bool overwrite,
                    const std::vector<std::string>& outputs) {
  RIM_CHECK(fs::is_directory(dir)) << "output folder '" << dir << "' does not exist";
  const std::string path = (fs::path(dir) / kRunManifestName).string();
  nlohmann::json inputs = nlohmann::json::object();
  if (request.inputs.is_object()) {
    for (auto it = request.inputs.begin(); it != request.inputs.end(); ++it) {
      if (!it->is_null()) inputs[it.key()] = *it;
    }
  }
  nlohmann::json now = {
      {"command", request.command},
      {"options", request.options.is_null() ? nlohmann::json::object() : request.options},
      {"inputs", inputs}};
  now["request_hash"] = RequestHash(now);
  now["code_version"] = CodeVersion();
  std::vector<std::string> present;
  for (const std::string& f : outputs) {
    if (fs::exists(fs::path(dir) / f)) present.push_back(f);
  }
  // Logs alone are no run to resume: an earlier run failed (or was killed) before its first
  // checkpoint.
  const bool only_logs = std::all_of(present.begin(), present.end(), [](const std::string& f) {
    return fs::path(f).extension() == ".jsonl";
  });
  auto write = [&] { WriteFileAtomic(path, now.dump(2) + "\n"); };
  auto clear = [&] {
    for (const std::string& f : present) fs::remove_all(fs::path(dir) / f);
  };
  if (!fs::exists(path)) {
    if (present.empty()) {
      write();
      return RunStart::kFresh;
    }
    if (overwrite || only_logs) {
      clear();
      write();
      return overwrite ? RunStart::kOverwritten : RunStart::kFresh;
    }
    // Without its run.json (deleted, or never copied with the folder) nothing says what request
    // made the checkpoint: resuming it with this request could continue it into a hybrid.
    RIM_FAIL() << "cannot resume '" << dir << "': it holds an earlier run (" << present.front()
               << ") but no " << kRunManifestName
               << " recording the request that started it, so this request cannot be checked "
                  "against it (was "
               << kRunManifestName
               << " deleted?); pass --overwrite to start over, or use another --out";
    return RunStart::kFresh;
  }
  nlohmann::json before;
  try {
    before = nlohmann::json::parse(ReadFileToString(path));
  } catch (const nlohmann::json::exception& e) {
    RIM_CHECK(overwrite) << "'" << path << "' is malformed (" << e.what()
                         << "); pass --overwrite to start over";
  }
  // run.json edited by hand (to make another request pass as this one) no longer matches the
  // hash written with it. Manifests written before the hash was recorded have none to compare.
  if (before.is_object() && before.contains("request_hash") && !overwrite) {
    RIM_CHECK(before["request_hash"] == RequestHash(before))
        << "cannot resume '" << dir << "': " << path
        << " was edited after the run started (its request no longer matches the request_hash "
           "written with it), so it does not tell what made the checkpoint; pass --overwrite to "
           "start over, or use another --out";
  }
  const std::vector<std::string> diff =
      before.is_object() ? Differences(before, now) : std::vector<std::string>{"run.json"};
  if (diff.empty()) {
    const std::string old_version = before.value("code_version", std::string());
    if (old_version != now["code_version"]) {
      spdlog::warn("'{}': the run started with {}, this is {}; resuming", dir, old_version,
                   now["code_version"].get<std::string>());
    }
    return RunStart::kResume;
  }
  if (overwrite) {
    clear();
    write();
    return RunStart::kOverwritten;
  }
  // An earlier run that failed before its first checkpoint (on its inputs, or killed while it
  // loaded them) left its run.json and at most a log: nothing to resume, so the corrected
  // request starts over instead of being refused as a different run.
  if (only_logs) {
    spdlog::info("'{}': the run recorded in {} wrote no checkpoint; starting this request afresh",
                 dir, kRunManifestName);
    clear();
    write();
    return RunStart::kFresh;
  }
  std::string list;
  for (const std::string& d : diff) list += "\n  " + d;
  RIM_FAIL() << "cannot resume '" << dir
             << "': this request differs from the one that started the run there (" << path
             << "):" << list << "\npass --overwrite to start over, or use another --out";
  return RunStart::kFresh;
}

}  // namespace rim
