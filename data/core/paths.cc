#include "data/core/paths.h"

#include <sys/stat.h>

#include <filesystem>
#include <optional>
#include <utility>

#include "data/core/check.h"

namespace rim {
namespace fs = std::filesystem;

namespace {

// A path as given, resolved, and (when it exists) the file it names.
struct Resolved {
  std::string given;
  fs::path path;
  std::optional<std::pair<dev_t, ino_t>> id;
};

Resolved Resolve(const std::string& p) {
  Resolved r;
  r.given = p;
  std::error_code ec;
  fs::path abs = fs::absolute(p, ec);
  if (ec) abs = fs::path(p);
  r.path = fs::weakly_canonical(abs, ec);
  if (ec) r.path = abs.lexically_normal();
  // "dir/" and "dir" are one folder
  if (!r.path.has_filename() && r.path.has_parent_path() && r.path != r.path.root_path())
    r.path = r.path.parent_path();
  struct stat st {};
  if (::stat(p.c_str(), &st) == 0) r.id = std::make_pair(st.st_dev, st.st_ino);
  return r;
}

bool Same(const Resolved& a, const Resolved& b) {
  return a.path == b.path || (a.id && b.id && *a.id == *b.id);
}

// `inner` strictly inside `outer` (both resolved).
bool Inside(const fs::path& inner, const fs::path& outer) {
  auto o = outer.begin(), i = inner.begin();
  for (; o != outer.end(); ++o, ++i) {
    if (i == inner.end() || *i != *o) return false;
  }
  return i != inner.end();
}

std::string Name(const Resolved& r) {
  return r.path.string() == r.given ? "'" + r.given + "'"
                                    : "'" + r.given + "' (" + r.path.string() + ")";
}

}  // namespace

void CheckOutputsAgainstInputs(const std::string& command, const std::vector<std::string>& inputs,
                               const std::vector<std::string>& outputs,
                               const std::vector<std::string>& input_trees) {
  std::vector<Resolved> in, trees, out;
  for (const auto& p : inputs)
    if (!p.empty()) in.push_back(Resolve(p));
  for (const auto& p : input_trees)
    if (!p.empty()) trees.push_back(Resolve(p));
  for (const auto& p : outputs) {
    if (p.empty()) continue;
    const Resolved o = Resolve(p);
    for (const auto& i : in) {
      RIM_CHECK(!Same(o, i)) << command << ": the output " << Name(o) << " is its input " << Name(i)
                             << (o.path == i.path ? "" : " (the same file)")
                             << "; writing it would destroy the input: choose another output";
    }
    for (const auto& t : trees) {
      RIM_CHECK(!Inside(o.path, t.path) && !Same(o, t))
          << command << ": the output " << Name(o) << " lies inside " << Name(t)
          << ", a folder it reads; choose an output outside it";
    }
    for (const auto& prev : out) {
      RIM_CHECK(!Same(o, prev)) << command << ": the outputs " << Name(prev) << " and " << Name(o)
                                << " are one file; one would overwrite the other";
    }
    out.push_back(o);
  }
}

void CheckOutputsAreNotDatabaseFiles(const std::string& command,
                                     const std::vector<std::string>& outputs) {
  for (const auto& p : outputs) {
    if (p.empty()) continue;
    std::error_code ec;
    if (!fs::exists(p, ec)) continue;  // a new file in a database folder is allowed
    const Resolved o = Resolve(p);
    for (fs::path dir = o.path.parent_path(); dir.has_relative_path(); dir = dir.parent_path()) {
      const bool database = fs::exists(dir / "views.csv", ec) ||
                            fs::exists(dir / "queries.csv", ec) ||
                            fs::exists(dir / "area.json", ec);
      if (!database) continue;
      const fs::path rel = o.path.lexically_relative(dir);
      const std::string first = rel.begin()->string();
      const std::string name = rel.filename().string();
      const bool manifest =
          rel == rel.filename() && ((name.rfind("views", 0) == 0 && rel.extension() == ".csv") ||
                                    name == "queries.csv" || name == "area.json");
      const bool data = rel != rel.filename() &&
                        (first == "images" || first == "coords" || first.rfind("index-", 0) == 0);
      RIM_CHECK(!manifest && !data)
          << command << ": the output " << Name(o) << " is a file of the database '" << dir.string()
          << "'; writing it would destroy the database: choose another output";
    }
  }
}

std::vector<std::string> DatabaseInputs(const std::string& dir, std::vector<std::string>* trees) {
  if (dir.empty()) return {};
  const fs::path d(dir);
  if (trees) {
    trees->push_back((d / "images").string());
    trees->push_back((d / "coords").string());
  }
  return {dir, (d / "views.csv").string(), (d / "queries.csv").string(),
          (d / "area.json").string()};
}

}  // namespace rim
