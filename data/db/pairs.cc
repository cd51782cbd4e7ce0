#include "data/db/pairs.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <map>
#include <random>
#include <sstream>

#include "data/core/check.h"
#include "data/core/fs.h"
#include "data/core/progress.h"
#include "data/db/csv.h"
#include "data/db/database.h"
#include "data/db/queries.h"

namespace rim {
namespace fs = std::filesystem;

namespace {

ViewGeometry Coarse(const PairView& v, int width) {
  const CoordinateMap m = CoordinateMap::Read(v.coords);
  const int w = std::min(width, m.width());
  const int h =
      std::max(1, static_cast<int>(std::lround(static_cast<double>(m.height()) * w / m.width())));
  return ViewGeometry::FromCoordinateMap(m, w, h);
}

std::string Relative(const std::string& path, const fs::path& base) {
  return fs::path(path).lexically_proximate(base).generic_string();
}

const char* const kColumns[] = {"id_a",       "image_a",   "coords_a",  "id_b",
                                "image_b",    "coords_b",  "overlap",   "overlap_ab",
                                "overlap_ba", "angle_deg", "distance_m"};

}  // namespace

std::vector<PairView> DatabasePairViews(const std::string& db_dir) {
  const ReferenceDb db = ReferenceDb::Open(db_dir);
  std::vector<PairView> out;
  for (const ViewRow& v : db.views()) {
    out.push_back({v.id, db.Path(v.image), db.Path(v.coords), v.ecef_from_cam, false});
  }
  return out;
}

std::vector<PairView> QueryPairViews(const std::string& queries_csv) {
  const fs::path dir = fs::path(queries_csv).parent_path();
  std::vector<PairView> out;
  for (const QueryRow& q : ReadQueriesCsv(queries_csv)) {
    RIM_CHECK(q.ecef_from_cam) << queries_csv << ": query " << q.id
                               << " has no ground-truth pose (pairs need one)";
    const std::string coords = (dir / "coords" / (q.id + ".rcm")).string();
    RIM_CHECK(fs::exists(coords)) << queries_csv << ": query " << q.id << " has no coordinate map '"
                                  << coords << "' (render the flight with a current `rim queries`)";
    out.push_back({q.id, (dir / q.image).string(), coords, *q.ecef_from_cam, true});
  }
  return out;
}

void PairOptions::Check() const {
  RIM_CHECK(min_overlap >= 0 && min_overlap <= max_overlap && max_overlap <= 1)
      << "overlap bounds must satisfy 0 <= min <= max <= 1, got [" << min_overlap << ", "
      << max_overlap << "]";
  RIM_CHECK(min_angle_deg >= 0 && min_angle_deg <= max_angle_deg)
      << "angle bounds must satisfy 0 <= min <= max, got [" << min_angle_deg << ", "
      << max_angle_deg << "]";
  RIM_CHECK(min_distance_m >= 0 && min_distance_m <= max_distance_m)
      << "distance bounds must satisfy 0 <= min <= max, got [" << min_distance_m << ", "
      << max_distance_m << "]";
  RIM_CHECK_GE(overlap_width, 4) << "overlap_width must be >= 4";
  RIM_CHECK(max_pairs_per_view >= 0 && max_pairs >= 0) << "pair caps must be >= 0";
  geometry.Check();
}

std::vector<ViewPair> SamplePairs(const std::vector<PairView>& first,
                                  const std::vector<PairView>& second, bool same_set,
                                  const PairOptions& o, PairReport* report) {
  o.Check();
  const auto t0 = std::chrono::steady_clock::now();
  PairReport rep;
  // Viewpoint-gap filter first (cheap), then the overlap on coarse depth maps of the survivors.
  std::vector<ViewPair> gap;
  for (size_t a = 0; a < first.size(); ++a) {
    for (size_t b = same_set ? a + 1 : 0; b < second.size(); ++b) {
      ++rep.candidates;
      const double dist =
          (first[a].ecef_from_cam.translation - second[b].ecef_from_cam.translation).norm();
      const double angle =
          RotationAngle(first[a].ecef_from_cam.rotation, second[b].ecef_from_cam.rotation) * 180 /
          M_PI;
      if (dist < o.min_distance_m || dist > o.max_distance_m || angle < o.min_angle_deg ||
          angle > o.max_angle_deg)
        continue;
      ViewPair p;
      p.a = a;
      p.b = b;
      p.angle_deg = angle;
      p.distance_m = dist;
      gap.push_back(p);
    }
  }
  rep.within_gap = static_cast<int64_t>(gap.size());
  std::map<size_t, ViewGeometry> ga, gb;  // coarse maps of the views that take part
  auto geometry = [&](std::map<size_t, ViewGeometry>& cache, const std::vector<PairView>& views,
                      size_t i) -> const ViewGeometry& {
    auto it = cache.find(i);
    if (it == cache.end()) it = cache.emplace(i, Coarse(views[i], o.overlap_width)).first;
    return it->second;
  };
  std::vector<ViewPair> kept;
  ProgressBar bar("pairs", static_cast<int64_t>(gap.size()), o.progress);
  for (ViewPair p : gap) {
    const ViewGeometry& a = geometry(ga, first, p.a);
    const ViewGeometry& b = same_set ? geometry(ga, first, p.b) : geometry(gb, second, p.b);
    p.overlap_ab = OverlapFraction(a, b, o.geometry);
    p.overlap_ba = p.overlap_ab > 0 ? OverlapFraction(b, a, o.geometry) : 0.0;
    if (p.overlap() >= o.min_overlap && p.overlap() <= o.max_overlap && p.overlap() > 0)
      kept.push_back(p);
    bar.Update(1);
  }
  bar.Finish();
  rep.within_overlap = static_cast<int64_t>(kept.size());
  std::mt19937_64 rng(o.seed);
  if (o.max_pairs_per_view > 0) {
    std::map<size_t, std::vector<ViewPair>> by_first;
    for (const ViewPair& p : kept) by_first[p.a].push_back(p);
    kept.clear();
    for (auto& [a, list] : by_first) {
      std::shuffle(list.begin(), list.end(), rng);
      if (list.size() > static_cast<size_t>(o.max_pairs_per_view))
        list.resize(o.max_pairs_per_view);
      kept.insert(kept.end(), list.begin(), list.end());
    }
  }
  if (o.max_pairs > 0 && static_cast<int64_t>(kept.size()) > o.max_pairs) {
    std::shuffle(kept.begin(), kept.end(), rng);
    kept.resize(static_cast<size_t>(o.max_pairs));
  }
  std::sort(kept.begin(), kept.end(), [](const ViewPair& x, const ViewPair& y) {
    return x.a != y.a ? x.a < y.a : x.b < y.b;
  });
  rep.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  if (report) *report = rep;
  return kept;
}

std::vector<PairRow> MakePairRows(const std::vector<PairView>& first,
                                  const std::vector<PairView>& second,
                                  const std::vector<ViewPair>& pairs) {
  std::vector<PairRow> rows;
  for (const ViewPair& p : pairs) {
    const PairView &a = first.at(p.a), &b = second.at(p.b);
    rows.push_back({a.id, a.image, a.coords, b.id, b.image, b.coords, p.overlap(), p.overlap_ab,
                    p.overlap_ba, p.angle_deg, p.distance_m});
  }
  return rows;
}

void WritePairsCsv(const std::string& path, const std::vector<PairRow>& rows) {
  const fs::path base = fs::absolute(fs::path(path)).parent_path();
  std::ostringstream s;
  s << CsvLine(std::vector<std::string>(std::begin(kColumns), std::end(kColumns)));
  auto rel = [&](const std::string& p) {
    return Relative(fs::absolute(p).lexically_normal().string(), base);
  };
  for (const PairRow& r : rows) {
    s << CsvLine({r.id_a, rel(r.image_a), rel(r.coords_a), r.id_b, rel(r.image_b), rel(r.coords_b),
                  FormatDouble(r.overlap), FormatDouble(r.overlap_ab), FormatDouble(r.overlap_ba),
                  FormatDouble(r.angle_deg), FormatDouble(r.distance_m)});
  }
  if (base.has_relative_path()) fs::create_directories(base);
  WriteFileAtomic(path, s.str());
}

namespace {

// Whether `file` (an absolute, normalised path) lies in a reference database or query set: some
// folder above it holds views.csv or queries.csv. `known` caches the answer per folder.
bool InsideDataFolder(const fs::path& file, std::map<std::string, bool>* known) {
  std::vector<std::string> seen;
  bool inside = false;
  for (fs::path d = file.parent_path(); !d.empty(); d = d.parent_path()) {
    const std::string key = d.string();
    const auto it = known->find(key);
    if (it != known->end()) {
      inside = it->second;
      break;
    }
    seen.push_back(key);
    std::error_code ec;
    if (fs::is_regular_file(d / "views.csv", ec) || fs::is_regular_file(d / "queries.csv", ec)) {
      inside = true;
      break;
    }
    if (d == d.parent_path()) break;  // the root
  }
  for (const std::string& k : seen) (*known)[k] = inside;
  return inside;
}

}  // namespace

std::vector<PairRow> ReadPairsCsv(const std::string& path) {
  const CsvTable t = CsvTable::Read(path);
  const fs::path base = fs::path(path).parent_path();
  for (const char* c : kColumns)
    RIM_CHECK(t.has(c)) << "'" << path << "': pairs file has no column '" << c << "'";
  std::vector<PairRow> rows;
  std::map<std::string, bool> data_folders;
  std::map<std::pair<std::string, std::string>, size_t> seen;  // (image_a, image_b) -> row
  // Every path must name an image / a coordinate map (.rcm) inside a reference database or query
  // set folder: a hand-edited "../../etc/passwd" is refused, not opened.
  auto resolve = [&](size_t r, const std::string& column) {
    const std::string& p = t.Get(r, column);
    RIM_CHECK(!p.empty()) << t.Where(r) << ": " << column << " path is empty";
    const std::string resolved = fs::path(p).is_absolute() ? fs::path(p).lexically_normal().string()
                                                           : (base / p).lexically_normal().string();
    const bool coords = column.rfind("coords", 0) == 0;
    RIM_CHECK((fs::path(resolved).extension() == ".rcm") == coords)
        << t.Where(r) << ": " << column << " '" << p << "' "
        << (coords ? "is not a coordinate map (.rcm)"
                   : "is a coordinate map (.rcm), not an image (image and coords swapped?)");
    RIM_CHECK(InsideDataFolder(fs::absolute(resolved).lexically_normal(), &data_folders))
        << t.Where(r) << ": " << column << " '" << p
        << "' is not inside a reference database or query set (no folder above it holds "
           "views.csv or queries.csv)";
    return resolved;
  };
  for (size_t r = 0; r < t.rows(); ++r) {
    PairRow row;
    row.id_a = t.Get(r, "id_a");
    row.image_a = resolve(r, "image_a");
    row.coords_a = resolve(r, "coords_a");
    row.id_b = t.Get(r, "id_b");
    row.image_b = resolve(r, "image_b");
    row.coords_b = resolve(r, "coords_b");
    row.overlap = t.GetDouble(r, "overlap");
    row.overlap_ab = t.GetDouble(r, "overlap_ab");
    row.overlap_ba = t.GetDouble(r, "overlap_ba");
    row.angle_deg = t.GetDouble(r, "angle_deg");
    row.distance_m = t.GetDouble(r, "distance_m");
    RIM_CHECK(row.overlap >= 0 && row.overlap <= 1)
        << t.Where(r) << ": overlap " << row.overlap << " outside [0, 1]";
    // A view paired with itself matches perfectly (precision 1), and a repeated row counts twice.
    RIM_CHECK(row.image_a != row.image_b && row.coords_a != row.coords_b)
        << t.Where(r) << ": pairs view " << row.id_a << " with itself ('" << t.Get(r, "image_a")
        << "')";
    const auto [at, fresh] = seen.emplace(std::make_pair(row.image_a, row.image_b), r);
    RIM_CHECK(fresh) << t.Where(r) << ": the pair " << row.id_a << " - " << row.id_b
                     << " is already row " << t.Line(at->second) << " (a duplicated row)";
    rows.push_back(std::move(row));
  }
  return rows;
}

}  // namespace rim
