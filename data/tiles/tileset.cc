#include "data/tiles/tileset.h"

#include <nlohmann/json.hpp>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <cctype>
#include <cmath>
#include <filesystem>
#include <limits>

#include "data/core/check.h"
#include "data/core/fs.h"

namespace rim {
namespace fs = std::filesystem;
using json = nlohmann::json;

namespace {

std::string Lower(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(), [](unsigned char c) { return std::tolower(c); });
  return s;
}

std::string Canonical(const std::string& path) {
  std::error_code ec;
  const fs::path c = fs::weakly_canonical(path, ec);
  return ec ? fs::absolute(path).lexically_normal().string() : c.string();
}

// A relative content URI resolved against the folder of the tileset that names it; query strings
// (as some servers append) are dropped, percent escapes of spaces undone.
std::string ResolveUri(const std::string& tileset_file, std::string uri) {
  const size_t q = uri.find('?');
  if (q != std::string::npos) uri.resize(q);
  std::string out;
  for (size_t i = 0; i < uri.size(); ++i) {
    if (uri[i] == '%' && i + 2 < uri.size() &&
        std::isxdigit(static_cast<unsigned char>(uri[i + 1])) &&
        std::isxdigit(static_cast<unsigned char>(uri[i + 2]))) {
      out.push_back(static_cast<char>(std::stoi(uri.substr(i + 1, 2), nullptr, 16)));
      i += 2;
    } else {
      out.push_back(uri[i]);
    }
  }
  RIM_CHECK(out.find("://") == std::string::npos)
      << "tileset '" << tileset_file << "': content '" << out
      << "' is a remote URI; download the tiles first (nothing here fetches tiles)";
  fs::path p(out);
  if (p.is_relative()) p = fs::path(tileset_file).parent_path() / p;
  return p.lexically_normal().string();
}

Eigen::Matrix4d ReadTransform(const json& j, const std::string& file) {
  RIM_CHECK(j.is_array() && j.size() == 16)
      << "tileset '" << file << "': a tile transform needs 16 numbers, got " << j.dump();
  Eigen::Matrix4d m;
  for (int i = 0; i < 16; ++i) {
    RIM_CHECK(j[i].is_number()) << "tileset '" << file << "': transform entry " << i
                                << " is not a number (" << j[i].dump() << ")";
    m(i % 4, i / 4) = j[i].get<double>();  // column-major
  }
  RIM_CHECK(m.allFinite()) << "tileset '" << file << "': a tile transform is not finite";
  return m;
}

BoundingVolume ReadVolume(const json& j, const std::string& file) {
  RIM_CHECK(j.is_object()) << "tileset '" << file << "': a tile has no boundingVolume";
  BoundingVolume v;
  const char* key = nullptr;
  size_t n = 0;
  if (j.contains("box")) {
    v.kind = BoundingVolume::Kind::kBox, key = "box", n = 12;
  } else if (j.contains("region")) {
    v.kind = BoundingVolume::Kind::kRegion, key = "region", n = 6;
  } else if (j.contains("sphere")) {
    v.kind = BoundingVolume::Kind::kSphere, key = "sphere", n = 4;
  } else {
    RIM_FAIL() << "tileset '" << file << "': boundingVolume " << j.dump()
               << " has none of box, region, sphere";
  }
  const json& a = j.at(key);
  RIM_CHECK(a.is_array() && a.size() == n) << "tileset '" << file << "': boundingVolume." << key
                                           << " needs " << n << " numbers, got " << a.dump();
  for (const json& x : a) {
    RIM_CHECK(x.is_number() && std::isfinite(x.get<double>()))
        << "tileset '" << file << "': boundingVolume." << key << " has a non-finite value "
        << x.dump();
    v.values.push_back(x.get<double>());
  }
  return v;
}

// The volume's points whose ECEF images bound it (corners; for a region a grid over its surface,
// since meridians and parallels curve).
std::vector<Eigen::Vector3d> VolumeEcefPoints(const BoundingVolume& v, const Eigen::Matrix4d& m) {
  std::vector<Eigen::Vector3d> pts;
  const auto& a = v.values;
  auto to_ecef = [&](const Eigen::Vector3d& p) { return (m * p.homogeneous()).head<3>().eval(); };
  if (v.kind == BoundingVolume::Kind::kBox) {
    const Eigen::Vector3d c(a[0], a[1], a[2]), x(a[3], a[4], a[5]), y(a[6], a[7], a[8]),
        z(a[9], a[10], a[11]);
    for (int i = 0; i < 8; ++i)
      pts.push_back(
          to_ecef(c + (i & 1 ? 1 : -1) * x + (i & 2 ? 1 : -1) * y + (i & 4 ? 1 : -1) * z));
  } else if (v.kind == BoundingVolume::Kind::kSphere) {
    const Eigen::Vector3d c(a[0], a[1], a[2]);
    // The sphere's radius in ECEF (a transform may scale): the largest column norm.
    const double r = a[3] * m.topLeftCorner<3, 3>().colwise().norm().maxCoeff();
    const Eigen::Vector3d ce = to_ecef(c);
    for (int i = 0; i < 8; ++i)
      pts.push_back(ce + r * Eigen::Vector3d(i & 1 ? 1 : -1, i & 2 ? 1 : -1, i & 4 ? 1 : -1));
  } else {  // region: radians, heights; not transformed (regions are in EPSG:4979)
    constexpr double kDeg = 180.0 / M_PI;
    constexpr int kSteps = 4;
    for (int i = 0; i <= kSteps; ++i)
      for (int k = 0; k <= kSteps; ++k)
        for (double h : {a[4], a[5]}) {
          const double lon = a[0] + (a[2] - a[0]) * i / kSteps;
          const double lat = a[1] + (a[3] - a[1]) * k / kSteps;
          pts.push_back(GeodeticToEcef({lat * kDeg, lon * kDeg, h}));
        }
  }
  return pts;
}

// The point a default area origin sits at: the volume's centre (a region's at its minimum height).
Eigen::Vector3d VolumeCentreEcef(const BoundingVolume& v, const Eigen::Matrix4d& m) {
  const auto& a = v.values;
  if (v.kind == BoundingVolume::Kind::kRegion) {
    constexpr double kDeg = 180.0 / M_PI;
    return GeodeticToEcef({0.5 * (a[1] + a[3]) * kDeg, 0.5 * (a[0] + a[2]) * kDeg, a[4]});
  }
  return (m * Eigen::Vector3d(a[0], a[1], a[2]).homogeneous()).head<3>();
}

}  // namespace

// Parses tile objects into Tileset::tiles_.
struct TilesetReader {
  Tileset* ts;
  std::string file;
  std::vector<std::string> chain;

  int Read(const json& j, int parent, const Eigen::Matrix4d& parent_ecef, bool parent_add) {
    RIM_CHECK(j.is_object()) << "tileset '" << file << "': a tile is not a JSON object";
    Tile t;
    t.parent = parent;
    t.source = file;
    t.chain = chain;
    t.ecef_from_tile = j.contains("transform")
                           ? (parent_ecef * ReadTransform(j["transform"], file)).eval()
                           : parent_ecef;
    t.volume = ReadVolume(j.value("boundingVolume", json()), file);
    RIM_CHECK(j.contains("geometricError") && j["geometricError"].is_number())
        << "tileset '" << file << "': a tile has no numeric geometricError";
    t.geometric_error = j["geometricError"].get<double>();
    RIM_CHECK(std::isfinite(t.geometric_error) && t.geometric_error >= 0)
        << "tileset '" << file << "': geometricError " << t.geometric_error
        << " is not a finite non-negative number";
    t.refine_add = parent_add;
    if (j.contains("refine")) {
      RIM_CHECK(j["refine"].is_string()) << "tileset '" << file << "': refine is not a string";
      const std::string r = Lower(j["refine"].get<std::string>());
      RIM_CHECK(r == "add" || r == "replace")
          << "tileset '" << file << "': refine must be ADD or REPLACE, got '"
          << j["refine"].get<std::string>() << "'";
      t.refine_add = r == "add";
    }
    std::vector<json> contents;
    if (j.contains("content")) contents.push_back(j["content"]);
    if (j.contains("contents")) {
      RIM_CHECK(j["contents"].is_array()) << "tileset '" << file << "': contents is not an array";
      for (const json& c : j["contents"]) contents.push_back(c);
    }
    for (const json& c : contents) {
      RIM_CHECK(c.is_object()) << "tileset '" << file << "': a tile content is not an object";
      std::string uri;
      if (c.contains("uri") && c["uri"].is_string())
        uri = c["uri"].get<std::string>();
      else if (c.contains("url") && c["url"].is_string())
        uri = c["url"].get<std::string>();
      RIM_CHECK(!uri.empty()) << "tileset '" << file << "': a tile content has no uri";
      const std::string path = ResolveUri(file, uri);
      if (Lower(fs::path(path).extension().string()) == ".json")
        t.external.push_back(path);
      else
        t.contents.push_back(path);
    }
    const int index = static_cast<int>(ts->tiles_.size());
    ts->tiles_.push_back(std::move(t));
    if (parent >= 0) ts->tiles_[parent].children.push_back(index);
    if (j.contains("children")) {
      RIM_CHECK(j["children"].is_array()) << "tileset '" << file << "': children is not an array";
      const Eigen::Matrix4d m = ts->tiles_[index].ecef_from_tile;
      const bool add = ts->tiles_[index].refine_add;
      for (const json& c : j["children"]) Read(c, index, m, add);
    }
    return index;
  }
};

bool Tileset::IsTilesetPath(const std::string& path) {
  return Lower(fs::path(path).extension().string()) == ".json";
}

void Tileset::ReadTree(const std::string& file, int parent, const Eigen::Matrix4d& parent_ecef,
                       bool parent_add, const std::vector<std::string>& chain_in) {
  RIM_CHECK(fs::exists(file)) << "tileset file '" << file << "' does not exist";
  const std::string canon = Canonical(file);
  for (const std::string& c : chain_in)
    RIM_CHECK(c != canon) << "tileset '" << file << "' refers to itself through its external "
                          << "tilesets (a cycle: " << chain_in.back() << " -> " << file << ")";
  json j;
  try {
    j = json::parse(ReadFileToString(file));
  } catch (const json::exception& e) {
    RIM_FAIL() << "tileset '" << file << "' is not valid JSON: " << e.what();
  }
  RIM_CHECK(j.is_object() && j.contains("root") && j["root"].is_object())
      << "tileset '" << file << "' has no root tile (is it a 3D Tiles tileset.json?)";
  if (j.contains("asset") && j["asset"].is_object() && j["asset"].contains("version")) {
    const std::string v = j["asset"]["version"].is_string()
                              ? j["asset"]["version"].get<std::string>()
                              : j["asset"]["version"].dump();
    if (v != "1.0" && v != "1.1" && v != "0.0")
      spdlog::warn("tileset '{}': asset version {} (read as 3D Tiles 1.1)", file, v);
  }
  std::vector<std::string> chain = chain_in;
  chain.push_back(canon);
  TilesetReader reader{this, file, chain};
  reader.Read(j["root"], parent, parent_ecef, parent_add);
}

Tileset Tileset::Open(const std::string& path, const std::optional<Geodetic>& origin) {
  Tileset ts;
  ts.path_ = path;
  ts.origin_ = origin;
  ts.ReadTree(path, -1, Eigen::Matrix4d::Identity(), false, {});
  const Tile& root = ts.tiles_[0];
  if (origin) {
    ts.area_ = EnuFrame(*origin);
  } else {
    ts.area_ = EnuFrame::FromEcef(VolumeCentreEcef(root.volume, root.ecef_from_tile));
    spdlog::info(
        "tileset '{}': area origin {:.8f}, {:.8f}, {:.3f} m (the root bounding volume's "
        "centre; --origin overrides)",
        path, ts.area_.origin().lat_deg, ts.area_.origin().lon_deg, ts.area_.origin().h_m);
  }
  const Eigen::Vector3d o = ts.area_.origin_ecef();
  const double r = o.norm();
  RIM_CHECK(std::isfinite(r) && r > 6.0e6 && r < 6.6e6)
      << "tileset '" << path << "': the root bounding volume's centre is " << r / 1000
      << " km from the Earth's centre, not near its surface (a tileset without a "
      << "georeferencing transform?); pass --origin LAT,LON,H";
  ts.ComputeBounds(0);
  return ts;
}

void Tileset::ComputeBounds(size_t first) {
  const Rigid3d enu_from_ecef = area_.enu_from_ecef();
  for (size_t i = first; i < tiles_.size(); ++i) {
    Tile& t = tiles_[i];
    t.enu_bounds.setEmpty();
    for (const auto& p : VolumeEcefPoints(t.volume, t.ecef_from_tile))
      t.enu_bounds.extend(enu_from_ecef * p);
  }
}

void Tileset::Expand(int index) {
  while (!tiles_[index].external.empty()) {
    const std::string file = tiles_[index].external.back();
    tiles_[index].external.pop_back();
    const size_t first = tiles_.size();
    const Eigen::Matrix4d m = tiles_[index].ecef_from_tile;
    const bool add = tiles_[index].refine_add;
    const std::vector<std::string> chain = tiles_[index].chain;
    ReadTree(file, index, m, add, chain);
    ComputeBounds(first);
  }
}

bool Tileset::Meets(const Tile& t, const LodRequest& r) const {
  if (!r.area) return true;
  const Eigen::AlignedBox2d b(t.enu_bounds.min().head<2>(), t.enu_bounds.max().head<2>());
  return b.intersects(*r.area);
}

bool Tileset::DetailedEnough(const Tile& t, const LodRequest& r) const {
  if (t.children.empty() && t.external.empty()) return true;
  if (r.focal_px <= 0) return false;
  const double distance = std::max(1.0, r.min_view_z - t.enu_bounds.max().z());
  return t.geometric_error * r.focal_px / distance <= r.max_sse;
}

void Tileset::Visit(int index, const LodRequest& r, std::vector<int>* out) {
  if (!Meets(tiles_[index], r)) return;
  const bool has_content = !tiles_[index].contents.empty();
  // A tile without renderable content (an external tileset's link, an empty tile) is refined.
  if (has_content && DetailedEnough(tiles_[index], r)) {
    out->push_back(index);
    return;
  }
  Expand(index);
  if (has_content && (tiles_[index].refine_add || tiles_[index].children.empty()))
    out->push_back(index);
  const std::vector<int> children = tiles_[index].children;  // Expand may grow tiles_
  for (int c : children) Visit(c, r, out);
}

std::vector<int> Tileset::Select(const LodRequest& r) {
  RIM_CHECK(std::isfinite(r.max_sse) && r.max_sse > 0)
      << "--max-sse must be a positive number of pixels, got " << r.max_sse;
  RIM_CHECK(std::isfinite(r.focal_px) && r.focal_px >= 0) << "focal length " << r.focal_px;
  std::vector<int> out;
  Visit(0, r, &out);
  return out;
}

LodRequest LodForViews(const EnuFrame& area, double ground_z,
                       const std::vector<Rigid3d>& ecef_from_cams, const PinholeCamera& camera,
                       double max_sse) {
  RIM_CHECK(!ecef_from_cams.empty()) << "no views to choose tiles for";
  LodRequest r;
  r.focal_px = std::min(camera.fx, camera.fy);
  r.max_sse = max_sse;
  r.min_view_z = std::numeric_limits<double>::infinity();
  const double half_diag =
      std::atan(std::hypot(camera.width / (2 * camera.fx), camera.height / (2 * camera.fy)));
  const Rigid3d enu_from_ecef = area.enu_from_ecef();
  Eigen::AlignedBox2d box;
  for (const Rigid3d& pose : ecef_from_cams) {
    const Rigid3d enu_from_cam = enu_from_ecef * pose;
    const Eigen::Vector3d p = enu_from_cam.translation;
    RIM_CHECK(p.allFinite()) << "a view's pose is not finite";
    const Eigen::Vector3d axis = enu_from_cam.rotation * Eigen::Vector3d::UnitZ();
    const double off_nadir = std::acos(std::clamp(-axis.z(), -1.0, 1.0));
    const double reach = std::max(0.0, p.z() - ground_z) *
                         std::tan(std::min(off_nadir + half_diag, 80 * M_PI / 180));
    box.extend(Eigen::Vector2d(p.x() - reach, p.y() - reach));
    box.extend(Eigen::Vector2d(p.x() + reach, p.y() + reach));
    r.min_view_z = std::min(r.min_view_z, p.z());
  }
  r.area = box;
  return r;
}

uint64_t TileCache::MeshBytes(const Mesh& m) {
  uint64_t n = m.vertices.size() * sizeof(Eigen::Vector3f) +
               m.faces.size() * sizeof(Eigen::Vector3i) + m.uvs.size() * sizeof(Eigen::Vector2f) +
               m.colors.size() * sizeof(Eigen::Vector3f) + m.face_material.size() * sizeof(int) +
               m.materials.size() * sizeof(Material);
  for (const Texture& t : m.textures) n += t.rgb.size();
  return n;
}

std::shared_ptr<const Mesh> TileCache::Get(int tile, const std::string& path,
                                           const Eigen::Matrix4d& ecef_from_tile,
                                           const EnuFrame& area, TilesetLoadStats* stats) {
  const std::string key = std::to_string(tile) + ":" + path;
  auto it = entries_.find(key);
  if (it != entries_.end()) {
    ++hits_;
    it->second.last_use = ++clock_;
    return it->second.mesh;
  }
  ++misses_;
  auto mesh = std::make_shared<Mesh>();
  mesh->area = area;
  // Shared texture files are shared within this content's mesh only (the cache's meshes are
  // appended to other meshes later).
  TilesetLoadStats local;
  AppendTileContent(path, ecef_from_tile, mesh.get(), &local);
  if (stats) {
    stats->bytes_read += local.bytes_read;
    for (const auto& [kind, n] : local.skipped) stats->skipped[kind] += n;
  }
  Entry e{mesh, MeshBytes(*mesh), ++clock_};
  bytes_ += e.bytes;
  entries_[key] = e;
  // Past the budget, the least recently used go (never the one just read).
  while (bytes_ > budget_ && entries_.size() > 1) {
    auto lru = entries_.end();
    for (auto i = entries_.begin(); i != entries_.end(); ++i)
      if (i->first != key && (lru == entries_.end() || i->second.last_use < lru->second.last_use))
        lru = i;
    if (lru == entries_.end()) break;
    bytes_ -= lru->second.bytes;
    entries_.erase(lru);
  }
  return mesh;
}

Mesh Tileset::Load(const LodRequest& r, TilesetLoadStats* stats_out, TileCache* cache) {
  TilesetLoadStats stats;
  const std::vector<int> selected = Select(r);
  stats.tiles_selected = static_cast<int>(selected.size());
  RIM_CHECK(!selected.empty()) << "tileset '" << path_
                               << "': no tile meets the requested area (the views' grid is "
                               << "outside the tileset's bounding volumes)";
  Mesh mesh;
  mesh.area = area_;
  for (int i : selected) {
    for (const std::string& c : tiles_[i].contents) {
      if (!fs::exists(c)) {
        ++stats.missing_contents;
        spdlog::debug("tileset '{}': content '{}' is missing", path_, c);
        continue;
      }
      if (cache) {
        mesh.Append(*cache->Get(i, c, tiles_[i].ecef_from_tile, area_, &stats));
      } else {
        AppendTileContent(c, tiles_[i].ecef_from_tile, &mesh, &stats);
      }
      ++stats.contents_read;
    }
  }
  if (stats.missing_contents > 0)
    spdlog::warn("tileset '{}': {} selected tile content file(s) are missing and were skipped",
                 path_, stats.missing_contents);
  for (const auto& [kind, n] : stats.skipped)
    spdlog::warn("tileset '{}': skipped {} {} (not supported)", path_, n, kind);
  RIM_CHECK(!mesh.faces.empty()) << "tileset '" << path_
                                 << "': the selected tiles hold no triangles ("
                                 << stats.tiles_selected << " tiles, " << stats.missing_contents
                                 << " missing contents)";
  mesh.Check(path_);
  spdlog::info("tileset '{}': {} tiles, {} contents ({:.1f} MB), {} triangles, {} textures", path_,
               stats.tiles_selected, stats.contents_read, stats.bytes_read / 1e6, mesh.faces.size(),
               mesh.textures.size());
  if (stats_out) *stats_out = stats;
  return mesh;
}

}  // namespace rim
