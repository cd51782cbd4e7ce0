#include "data/db/database.h"

#include <nlohmann/json.hpp>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <map>

#include "data/core/check.h"
#include "data/core/fs.h"
#include "data/db/csv.h"

namespace rim {
namespace fs = std::filesystem;

namespace {

const std::vector<std::string> kViewColumns = {"index",
                                               "id",
                                               "image",
                                               "coords",
                                               "x_ecef",
                                               "y_ecef",
                                               "z_ecef",
                                               "qw",
                                               "qx",
                                               "qy",
                                               "qz",
                                               "lat",
                                               "lon",
                                               "h",
                                               "yaw",
                                               "pitch",
                                               "roll",
                                               "width",
                                               "height",
                                               "fx",
                                               "fy",
                                               "cx",
                                               "cy",
                                               "ix",
                                               "iy",
                                               "ialt",
                                               "ipitch",
                                               "iyaw",
                                               "valid_fraction"};

}  // namespace

void WriteViewsCsv(const std::string& path, const std::vector<ViewRow>& rows) {
  WriteFileAtomic(path, [&](std::ostream& out) {
    out << CsvLine(kViewColumns);
    for (const ViewRow& r : rows) {
      const auto& q = r.ecef_from_cam.rotation;
      const auto& t = r.ecef_from_cam.translation;
      out << CsvLine({std::to_string(r.index),
                      r.id,
                      r.image,
                      r.coords,
                      FormatDouble(t.x()),
                      FormatDouble(t.y()),
                      FormatDouble(t.z()),
                      FormatDouble(q.w()),
                      FormatDouble(q.x()),
                      FormatDouble(q.y()),
                      FormatDouble(q.z()),
                      FormatDouble(r.position.lat_deg),
                      FormatDouble(r.position.lon_deg),
                      FormatDouble(r.position.h_m),
                      FormatDouble(r.attitude.yaw_deg),
                      FormatDouble(r.attitude.pitch_deg),
                      FormatDouble(r.attitude.roll_deg),
                      std::to_string(r.camera.width),
                      std::to_string(r.camera.height),
                      FormatDouble(r.camera.fx),
                      FormatDouble(r.camera.fy),
                      FormatDouble(r.camera.cx),
                      FormatDouble(r.camera.cy),
                      std::to_string(r.ix),
                      std::to_string(r.iy),
                      std::to_string(r.ialt),
                      std::to_string(r.ipitch),
                      std::to_string(r.iyaw),
                      FormatDouble(r.valid_fraction)});
    }
  });
}

std::vector<ViewRow> ReadViewsCsv(const std::string& path, std::vector<size_t>* lines) {
  const CsvTable t = CsvTable::Read(path);
  if (lines) {
    lines->clear();
    for (size_t r = 0; r < t.rows(); ++r) lines->push_back(t.Line(r));
  }
  for (const auto& c : kViewColumns)
    RIM_CHECK(t.has(c)) << "'" << path << "' has no column '" << c << "'";
  std::vector<ViewRow> rows;
  std::map<std::string, size_t> ids, files;  // first row of each id and of each image / coords path
  for (size_t r = 0; r < t.rows(); ++r) {
    ViewRow v;
    const double index = t.GetDouble(r, "index");
    RIM_CHECK(std::isfinite(index) && index == std::floor(index) && index >= 0 && index < 9.0e15)
        << t.Where(r) << ": column 'index' must be a non-negative integer, got '"
        << t.Get(r, "index") << "'";
    v.index = static_cast<int64_t>(index);
    v.id = t.Get(r, "id");
    v.image = t.Get(r, "image");
    v.coords = t.Get(r, "coords");
    RIM_CHECK(!v.id.empty() && !v.image.empty() && !v.coords.empty())
        << t.Where(r) << ": empty id, image or coords";
    v.image = CheckManifestPath(v.image, t.Where(r) + " (id " + v.id + ")", "image");
    v.coords = CheckManifestPath(v.coords, t.Where(r) + " (id " + v.id + ")", "coords");
    // Duplicates: a view listed twice (or two views on one file) would be retrieved twice, or
    // pose a view with another's coordinates.
    const auto [id_at, new_id] = ids.emplace(v.id, r);
    RIM_CHECK(new_id) << t.Where(r) << ": view id " << v.id << " already appears in row "
                      << t.Line(id_at->second);
    for (const std::string& f : {v.image, v.coords}) {
      const auto [at, fresh] = files.emplace(f, r);
      RIM_CHECK(fresh) << t.Where(r) << " (id " << v.id << "): '" << f
                       << "' is already the file of row " << t.Line(at->second);
    }
    const Eigen::Vector3d pos(t.GetDouble(r, "x_ecef"), t.GetDouble(r, "y_ecef"),
                              t.GetDouble(r, "z_ecef"));
    const Eigen::Quaterniond q(t.GetDouble(r, "qw"), t.GetDouble(r, "qx"), t.GetDouble(r, "qy"),
                               t.GetDouble(r, "qz"));
    RIM_CHECK(pos.allFinite() && q.coeffs().allFinite())
        << t.Where(r) << " (id " << v.id << "): pose is not finite";
    RIM_CHECK(std::abs(q.norm() - 1.0) < 1e-6)
        << t.Where(r) << " (id " << v.id << "): quaternion norm " << q.norm() << " is not 1";
    v.ecef_from_cam = Rigid3d(q, pos);
    v.position = {t.GetDouble(r, "lat"), t.GetDouble(r, "lon"), t.GetDouble(r, "h")};
    v.attitude = {t.GetDouble(r, "yaw"), t.GetDouble(r, "pitch"), t.GetDouble(r, "roll")};
    v.camera.width = t.GetInt(r, "width");
    v.camera.height = t.GetInt(r, "height");
    v.camera.fx = t.GetDouble(r, "fx");
    v.camera.fy = t.GetDouble(r, "fy");
    v.camera.cx = t.GetDouble(r, "cx");
    v.camera.cy = t.GetDouble(r, "cy");
    try {
      v.camera.Check();
    } catch (const Error& e) {
      RIM_FAIL() << t.Where(r) << " (id " << v.id << "): " << e.what();
    }
    v.ix = t.GetInt(r, "ix");
    v.iy = t.GetInt(r, "iy");
    v.ialt = t.GetInt(r, "ialt");
    v.ipitch = t.GetInt(r, "ipitch");
    v.iyaw = t.GetInt(r, "iyaw");
    v.valid_fraction = t.GetDouble(r, "valid_fraction");
    rows.push_back(std::move(v));
  }
  return rows;
}

void WriteAreaJson(const std::string& path, const EnuFrame& area, const std::string& note) {
  nlohmann::json j;
  j["format"] = "rim-reference-db";
  j["version"] = 1;
  j["origin"] = {
      {"lat", area.origin().lat_deg}, {"lon", area.origin().lon_deg}, {"h", area.origin().h_m}};
  j["origin_ecef"] = {area.origin_ecef().x(), area.origin_ecef().y(), area.origin_ecef().z()};
  j["coordinates"] =
      "coords/*.rcm: 24-bit z-depth + camera pose; points are ECEF minus origin_ecef";
  j["note"] = note;
  WriteFileAtomic(path, j.dump(2) + "\n");
}

EnuFrame ReadAreaJson(const std::string& path) {
  try {
    const auto j = nlohmann::json::parse(ReadFileToString(path));
    const auto& o = j.at("origin");
    return EnuFrame(
        Geodetic{o.at("lat").get<double>(), o.at("lon").get<double>(), o.at("h").get<double>()});
  } catch (const nlohmann::json::exception& e) {
    RIM_FAIL() << "'" << path << "': " << e.what();
  }
}

void CheckRenderedAs(const RenderedAs& head, const ViewRow& row, const Eigen::Vector3d& origin_ecef,
                     const std::string& what) {
  RIM_CHECK(head.camera.width == row.camera.width && head.camera.height == row.camera.height)
      << what << " is " << head.camera.width << "x" << head.camera.height
      << " but the row declares " << row.camera.width << "x" << row.camera.height;
  const PinholeCamera& a = head.camera;
  const PinholeCamera& b = row.camera;
  const double tol = 1e-6 * std::max(1.0, std::abs(b.fx));
  RIM_CHECK(std::abs(a.fx - b.fx) <= tol && std::abs(a.fy - b.fy) <= tol &&
            std::abs(a.cx - b.cx) <= tol && std::abs(a.cy - b.cy) <= tol)
      << what << " has intrinsics fx=" << a.fx << " fy=" << a.fy << " cx=" << a.cx << " cy=" << a.cy
      << " but the row declares fx=" << b.fx << " fy=" << b.fy << " cx=" << b.cx << " cy=" << b.cy;
  const double moved = (head.ecef_from_cam.translation - row.ecef_from_cam.translation).norm();
  RIM_CHECK_LE(moved, kCrossCheckPositionM)
      << what << " was rendered from a camera position " << moved
      << " m away from the row's pose (tolerance " << kCrossCheckPositionM << " m)";
  const double turned = head.ecef_from_cam.rotation.angularDistance(row.ecef_from_cam.rotation);
  RIM_CHECK_LE(turned, kCrossCheckRotationRad)
      << what << " was rendered with a camera rotation " << turned
      << " rad away from the row's (tolerance " << kCrossCheckRotationRad << " rad)";
  const double shifted = (head.origin_ecef - origin_ecef).norm();
  RIM_CHECK_LE(shifted, kCrossCheckPositionM)
      << what << " is relative to an area origin " << shifted
      << " m away from area.json's (tolerance " << kCrossCheckPositionM << " m)";
}

void CheckCoordinateHeader(const CoordinateMap& head, const ViewRow& row,
                           const Eigen::Vector3d& origin_ecef, const std::string& coords_path,
                           const std::string& where) {
  CheckRenderedAs({head.camera(), head.ecef_from_cam(), head.origin_ecef()}, row, origin_ecef,
                  where + " (id " + row.id + "): coordinate map '" + coords_path + "'");
}

ReferenceDb ReferenceDb::Open(const std::string& dir, bool require_coordinates) {
  ReferenceDb db;
  db.dir_ = dir;
  db.area_ = ReadAreaJson(dir + "/area.json");
  db.views_ = ReadViewsCsv(dir + "/views.csv", &db.lines_);
  for (size_t i = 0; i < db.views_.size(); ++i) {
    const ViewRow& v = db.views_[i];
    const std::string where = "'" + dir + "/views.csv' row " + std::to_string(db.lines_[i]);
    RIM_CHECK(fs::is_regular_file(db.Path(v.image)))
        << where << " (id " << v.id << "): image '" << v.image << "' is missing";
    if (!require_coordinates) continue;
    RIM_CHECK(fs::is_regular_file(db.Path(v.coords)))
        << where << " (id " << v.id << "): coordinate map '" << v.coords << "' is missing";
    CheckCoordinateHeader(CoordinateMap::ReadHeader(db.Path(v.coords)), v, db.area_.origin_ecef(),
                          db.Path(v.coords), where);
  }
  return db;
}

CoordinateMap ReferenceDb::LoadCoordinates(size_t i) const {
  RIM_CHECK_LT(i, views_.size()) << "view index " << i << " out of range (" << views_.size()
                                 << " views)";
  CoordinateMap m = CoordinateMap::Read(Path(views_[i].coords));
  CheckCoordinateHeader(
      m, views_[i], area_.origin_ecef(), Path(views_[i].coords),
      "'" + dir_ + "/views.csv' row " + std::to_string(i < lines_.size() ? lines_[i] : i + 2));
  return m;
}

}  // namespace rim
