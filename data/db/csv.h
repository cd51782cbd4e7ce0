// Minimal CSV for manifests: a header row, comma-separated fields, no quoting (writers reject
// fields with commas or newlines). Readers report "<file> row <n>" in every error.
#pragma once

#include <map>
#include <string>
#include <vector>

namespace rim {

class CsvTable {
 public:
  static CsvTable Read(const std::string& path);
  const std::string& path() const { return path_; }
  size_t rows() const { return rows_.size(); }
  bool has(const std::string& column) const { return columns_.count(column) > 0; }
  // Field of row r (0-based data row) in a column; errors name the file, row and column.
  const std::string& Get(size_t r, const std::string& column) const;
  double GetDouble(size_t r, const std::string& column) const;  // "nan" parses to NaN
  int GetInt(size_t r, const std::string& column) const;
  // "'<path>' row <n>": n is the file's line number of data row r (the header is line 1; blank
  // lines, which are skipped, still count), as an editor shows it.
  std::string Where(size_t r) const;
  size_t Line(size_t r) const { return lines_.at(r); }

 private:
  std::string path_;
  std::map<std::string, size_t> columns_;
  std::vector<std::vector<std::string>> rows_;
  std::vector<size_t> lines_;  // file line number of each data row
};

// Joins fields with commas; throws if a field contains a comma or newline.
std::string CsvLine(const std::vector<std::string>& fields);
std::string FormatDouble(double v);  // round-trippable (%.17g)

// A manifest path (image, coordinate map) must be relative and stay inside the manifest's folder
// after lexical normalisation: refuses empty, absolute and escaping ("../x", "a/../../x") paths
// with an error that starts with `where` (e.g. "'db/views.csv' row 3 (id v1)") and names the
// column. Returns the normalised path.
std::string CheckManifestPath(const std::string& path, const std::string& where,
                              const std::string& column);

}  // namespace rim
