#include "data/db/csv.h"

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <sstream>

#include "data/core/check.h"
#include "data/core/fs.h"

namespace rim {
namespace {
std::vector<std::string> Split(const std::string& line) {
  std::vector<std::string> out;
  std::string cur;
  for (char c : line) {
    if (c == ',') {
      out.push_back(cur);
      cur.clear();
    } else if (c != '\r') {
      cur += c;
    }
  }
  out.push_back(cur);
  return out;
}
}  // namespace

CsvTable CsvTable::Read(const std::string& path) {
  CsvTable t;
  t.path_ = path;
  RIM_CHECK(!std::filesystem::is_directory(path)) << "'" << path << "' is a folder, not a CSV file";
  std::istringstream in(ReadFileToString(path));
  std::string line;
  RIM_CHECK(std::getline(in, line)) << "'" << path << "' is empty (expected a CSV header)";
  if (line.rfind("\xEF\xBB\xBF", 0) == 0)
    line.erase(0, 3);  // a UTF-8 byte-order mark (spreadsheet exports)
  const auto header = Split(line);
  for (size_t i = 0; i < header.size(); ++i) {
    RIM_CHECK(t.columns_.emplace(header[i], i).second)
        << "'" << path << "': column '" << header[i] << "' appears twice in the header";
  }
  size_t n = 1;
  while (std::getline(in, line)) {
    ++n;
    if (line.empty() || line == "\r") continue;
    auto fields = Split(line);
    RIM_CHECK_EQ(fields.size(), header.size())
        << "'" << path << "' row " << n << ": " << fields.size() << " fields, header has "
        << header.size();
    t.rows_.push_back(std::move(fields));
    t.lines_.push_back(n);
  }
  return t;
}

std::string CsvTable::Where(size_t r) const {
  return "'" + path_ + "' row " + std::to_string(r < lines_.size() ? lines_[r] : r + 2);
}

const std::string& CsvTable::Get(size_t r, const std::string& column) const {
  auto it = columns_.find(column);
  RIM_CHECK(it != columns_.end()) << "'" << path_ << "' has no column '" << column << "'";
  return rows_.at(r)[it->second];
}

double CsvTable::GetDouble(size_t r, const std::string& column) const {
  const std::string& s = Get(r, column);
  char* end = nullptr;
  const double v = std::strtod(s.c_str(), &end);
  RIM_CHECK(!s.empty() && end == s.c_str() + s.size())
      << Where(r) << ": column '" << column << "' is not a number: '" << s << "'";
  return v;
}

int GetIntImpl(const CsvTable& t, size_t r, const std::string& column) {
  const double v = t.GetDouble(r, column);
  RIM_CHECK(std::isfinite(v) && v == std::floor(v))
      << t.Where(r) << ": column '" << column << "' is not an integer";
  RIM_CHECK(std::abs(v) <= 2147483647.0) << t.Where(r) << ": column '" << column << "' value "
                                         << t.Get(r, column) << " is out of range";
  return static_cast<int>(v);
}

int CsvTable::GetInt(size_t r, const std::string& column) const {
  return GetIntImpl(*this, r, column);
}

std::string CsvLine(const std::vector<std::string>& fields) {
  std::string out;
  for (size_t i = 0; i < fields.size(); ++i) {
    RIM_CHECK(fields[i].find_first_of(",\n\r") == std::string::npos)
        << "CSV field may not contain commas or newlines: '" << fields[i] << "'";
    if (i) out += ',';
    out += fields[i];
  }
  return out + "\n";
}

std::string CheckManifestPath(const std::string& path, const std::string& where,
                              const std::string& column) {
  RIM_CHECK(!path.empty()) << where << ": " << column << " path is empty";
  const std::filesystem::path p(path);
  RIM_CHECK(!p.is_absolute() && !p.has_root_name() && !p.has_root_directory())
      << where << ": " << column << " path '" << path
      << "' is absolute; manifest paths must be relative to the manifest's folder";
  const std::filesystem::path n = p.lexically_normal();
  const std::string first = n.empty() ? std::string() : n.begin()->string();
  RIM_CHECK(!n.empty() && first != ".." && n != "." && n.filename() != "")
      << where << ": " << column << " path '" << path
      << "' leaves the manifest's folder (or names the folder itself); manifest paths must stay "
         "inside it";
  return n.string();
}

std::string FormatDouble(double v) {
  char buf[40];
  std::snprintf(buf, sizeof(buf), "%.17g", v);
  return buf;
}

}  // namespace rim
