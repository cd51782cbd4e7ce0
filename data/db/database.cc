#include "data/db/database.h"

#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <map>
#include <optional>
#include <regex>

#include "data/core/check.h"
#include "data/core/fs.h"
#include "data/core/progress.h"
#include "data/db/csv.h"

namespace rim {
namespace fs = std::filesystem;

namespace {

const std::vector<std::string> kViewColumns = {
    "index", "id", "image", "coords", "x_ecef", "y_ecef", "z_ecef", "qw", "qx", "qy", "qz", "lat", "lon", "h", "yaw",
    "pitch", "roll", "width", "height", "fx", "fy", "cx", "cy", "ix", "iy", "ialt", "ipitch", "iyaw", "valid_fraction"};

}  // namespace

void WriteViewsCsv(const std::string& path, const std::vector<ViewRow>& rows) {
  WriteFileAtomic(path, [&](std::ostream& out) {
    out << CsvLine(kViewColumns);
    for (const ViewRow& r : rows) {
      const auto& q = r.ecef_from_cam.rotation;
      const auto& t = r.ecef_from_cam.translation;
      out << CsvLine({std::to_string(r.index), r.id, r.image, r.coords, FormatDouble(t.x()), FormatDouble(t.y()),
                      FormatDouble(t.z()), FormatDouble(q.w()), FormatDouble(q.x()), FormatDouble(q.y()),
                      FormatDouble(q.z()), FormatDouble(r.position.lat_deg), FormatDouble(r.position.lon_deg),
                      FormatDouble(r.position.h_m), FormatDouble(r.attitude.yaw_deg), FormatDouble(r.attitude.pitch_deg),
                      FormatDouble(r.attitude.roll_deg), std::to_string(r.camera.width), std::to_string(r.camera.height),
                      FormatDouble(r.camera.fx), FormatDouble(r.camera.fy), FormatDouble(r.camera.cx),
                      FormatDouble(r.camera.cy), std::to_string(r.ix), std::to_string(r.iy), std::to_string(r.ialt),
                      std::to_string(r.ipitch), std::to_string(r.iyaw), FormatDouble(r.valid_fraction)});
    }
  });
}

std::vector<ViewRow> ReadViewsCsv(const std::string& path) {
  const CsvTable t = CsvTable::Read(path);
  for (const auto& c : kViewColumns) RIM_CHECK(t.has(c)) << "'" << path << "' has no column '" << c << "'";
  std::vector<ViewRow> rows;
  for (size_t r = 0; r < t.rows(); ++r) {
    ViewRow v;
    v.index = static_cast<int64_t>(t.GetDouble(r, "index"));
    v.id = t.Get(r, "id");
    v.image = t.Get(r, "image");
    v.coords = t.Get(r, "coords");
    RIM_CHECK(!v.id.empty() && !v.image.empty() && !v.coords.empty()) << t.Where(r) << ": empty id, image or coords";
    const Eigen::Vector3d pos(t.GetDouble(r, "x_ecef"), t.GetDouble(r, "y_ecef"), t.GetDouble(r, "z_ecef"));
    const Eigen::Quaterniond q(t.GetDouble(r, "qw"), t.GetDouble(r, "qx"), t.GetDouble(r, "qy"), t.GetDouble(r, "qz"));
    RIM_CHECK(pos.allFinite() && q.coeffs().allFinite()) << t.Where(r) << " (id " << v.id << "): pose is not finite";
    RIM_CHECK(std::abs(q.norm() - 1.0) < 1e-6) << t.Where(r) << " (id " << v.id << "): quaternion norm " << q.norm()
                                               << " is not 1";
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
  j["origin"] = {{"lat", area.origin().lat_deg}, {"lon", area.origin().lon_deg}, {"h", area.origin().h_m}};
  j["origin_ecef"] = {area.origin_ecef().x(), area.origin_ecef().y(), area.origin_ecef().z()};
  j["coordinates"] = "coords/*.rcm: 24-bit z-depth + camera pose; points are ECEF minus origin_ecef";
  j["note"] = note;
  WriteFileAtomic(path, j.dump(2) + "\n");
}

EnuFrame ReadAreaJson(const std::string& path) {
  try {
    const auto j = nlohmann::json::parse(ReadFileToString(path));
    const auto& o = j.at("origin");
    return EnuFrame(Geodetic{o.at("lat").get<double>(), o.at("lon").get<double>(), o.at("h").get<double>()});
  } catch (const nlohmann::json::exception& e) {
    RIM_FAIL() << "'" << path << "': " << e.what();
  }
}

void BuildOptions::Check() const {
  camera.Check();
  render.Check();
  RIM_CHECK(image_format == "jpg" || image_format == "png") << "image format must be jpg or png, got '" << image_format << "'";
  RIM_CHECK(jpeg_quality >= 1 && jpeg_quality <= 100) << "JPEG quality must be in [1, 100]";
  RIM_CHECK(depth_step_m > 0 && depth_step_m <= 0.01) << "depth step must be in (0, 1 cm]";
  RIM_CHECK(min_valid_fraction >= 0 && min_valid_fraction <= 1) << "min_valid_fraction must be in [0, 1]";
}

namespace {

std::string EncodeImage(const RenderedView& v, const BuildOptions& o) {
  cv::Mat rgb(v.height, v.width, CV_8UC3, const_cast<uint8_t*>(v.rgb.data())), bgr;
  cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
  std::vector<uint8_t> buf;
  std::vector<int> params;
  if (o.image_format == "jpg") params = {cv::IMWRITE_JPEG_QUALITY, o.jpeg_quality};
  RIM_CHECK(cv::imencode("." + o.image_format, bgr, buf, params)) << "cannot encode image";
  return std::string(buf.begin(), buf.end());
}

ViewRow RowFor(const ViewSpec& s, const std::string& image, const std::string& coords, const PinholeCamera& cam,
               double valid_fraction) {
  ViewRow r;
  r.index = s.index;
  r.id = s.id;
  r.image = image;
  r.coords = coords;
  r.ecef_from_cam = s.ecef_from_cam;
  r.position = s.position;
  r.attitude = s.attitude;
  r.camera = cam;
  r.ix = s.ix;
  r.iy = s.iy;
  r.ialt = s.ialt;
  r.ipitch = s.ipitch;
  r.iyaw = s.iyaw;
  r.valid_fraction = valid_fraction;
  return r;
}

}  // namespace

BuildReport BuildDatabase(const Renderer& renderer, const std::vector<ViewSpec>& views, const std::string& dir,
                          const BuildOptions& o) {
  o.Check();
  fs::create_directories(fs::path(dir) / "images");
  fs::create_directories(fs::path(dir) / "coords");
  const EnuFrame& area = renderer.mesh().area;
  const std::string area_path = dir + "/area.json";
  if (fs::exists(area_path)) {
    const EnuFrame old = ReadAreaJson(area_path);
    RIM_CHECK((old.origin_ecef() - area.origin_ecef()).norm() < 1e-6)
        << "'" << area_path << "' has another area origin than the mesh: refusing to mix databases";
  } else {
    WriteAreaJson(area_path, area, "rendered by rim render");
  }
  BuildReport rep;
  const auto start = std::chrono::steady_clock::now();
  std::vector<ViewRow> rows;
  ProgressBar bar(o.label, static_cast<int64_t>(views.size()), o.progress);
  const int64_t npix = static_cast<int64_t>(o.camera.width) * o.camera.height;
  for (const ViewSpec& s : views) {
    const std::string image = "images/" + s.id + "." + o.image_format, coords = "coords/" + s.id + ".rcm";
    const std::string image_path = dir + "/" + image, coords_path = dir + "/" + coords;
    const std::string dropped_path = dir + "/coords/" + s.id + ".dropped";
    if (fs::exists(dropped_path)) {
      ++rep.dropped;
      bar.Update(1, "resumed");
      continue;
    }
    if (fs::exists(coords_path) && fs::exists(image_path)) {
      const CoordinateMap head = CoordinateMap::ReadHeader(coords_path);
      RIM_CHECK(head.width() == o.camera.width && head.height() == o.camera.height)
          << "'" << coords_path << "' was rendered at " << head.width() << "x" << head.height() << ", this run uses "
          << o.camera.width << "x" << o.camera.height;
      rows.push_back(RowFor(s, image, coords, o.camera, static_cast<double>(head.num_valid()) / npix));
      ++rep.resumed;
      rep.image_bytes += FileSize(image_path);
      rep.coord_bytes += FileSize(coords_path);
      rep.pixels += npix;
      bar.Update(1, "resumed");
      continue;
    }
    const RenderedView v = renderer.Render(o.camera, s.ecef_from_cam, o.render);
    ++rep.rendered;
    if (v.valid_fraction() < o.min_valid_fraction) {
      WriteFileAtomic(dropped_path, "valid_fraction " + FormatDouble(v.valid_fraction()) + "\n");
      ++rep.dropped;
      bar.Update(1);
      continue;
    }
    const std::string jpg = EncodeImage(v, o);
    WriteFileAtomic(image_path, jpg);
    const std::string cmap =
        CoordinateMap::FromDepth(o.camera, s.ecef_from_cam, area.origin_ecef(), v.depth, o.depth_step_m).Encode();
    WriteFileAtomic(coords_path, cmap);  // last: its presence marks the view complete
    rep.image_bytes += jpg.size();
    rep.coord_bytes += cmap.size();
    rep.pixels += npix;
    rows.push_back(RowFor(s, image, coords, o.camera, v.valid_fraction()));
    bar.Update(1);
  }
  bar.Finish();
  WriteViewsCsv(dir + "/" + o.manifest, rows);
  rep.kept = static_cast<int64_t>(rows.size());
  rep.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return rep;
}

int64_t MergeShards(const std::vector<std::string>& inputs, const std::string& out) {
  RIM_CHECK(!inputs.empty()) << "merge needs at least one input folder";
  const std::regex pattern(R"(views\.shard-(\d+)-of-(\d+)\.csv)");
  std::map<int, std::pair<std::string, std::string>> shards;  // index -> (folder, manifest)
  int count = -1;
  std::optional<EnuFrame> area;
  for (const std::string& in : inputs) {
    RIM_CHECK(fs::is_directory(in)) << "shard folder '" << in << "' does not exist";
    const EnuFrame a = ReadAreaJson(in + "/area.json");
    if (area) {
      RIM_CHECK((a.origin_ecef() - area->origin_ecef()).norm() < 1e-6)
          << "'" << in << "/area.json' has another area origin than '" << inputs[0] << "'";
    } else {
      area = a;
    }
    for (const auto& e : fs::directory_iterator(in)) {
      std::smatch m;
      const std::string name = e.path().filename().string();
      if (!std::regex_match(name, m, pattern)) continue;
      const int i = std::stoi(m[1]), n = std::stoi(m[2]);
      RIM_CHECK(count < 0 || n == count) << "'" << e.path().string() << "' is a shard of " << n << ", others of " << count;
      count = n;
      RIM_CHECK(!shards.count(i)) << "shard " << i << " found twice: '" << shards[i].first << "' and '" << in << "'";
      shards[i] = {in, e.path().string()};
    }
  }
  RIM_CHECK(count > 0) << "no views.shard-<i>-of-<n>.csv manifest in the input folders";
  for (int i = 0; i < count; ++i) RIM_CHECK(shards.count(i)) << "shard " << i << " of " << count << " is missing";
  fs::create_directories(fs::path(out) / "images");
  fs::create_directories(fs::path(out) / "coords");
  std::vector<ViewRow> all;
  for (const auto& [i, where] : shards) {
    const auto rows = ReadViewsCsv(where.second);
    const bool same = fs::equivalent(fs::path(where.first), fs::path(out));
    for (const ViewRow& r : rows) {
      if (!same) {
        for (const std::string& rel : {r.image, r.coords}) {
          const fs::path dst = fs::path(out) / rel;
          if (!fs::exists(dst)) {
            const fs::path tmp = dst.string() + ".tmp-merge";
            fs::copy_file(fs::path(where.first) / rel, tmp, fs::copy_options::overwrite_existing);
            fs::rename(tmp, dst);
          }
        }
      }
      all.push_back(r);
    }
  }
  std::sort(all.begin(), all.end(), [](const ViewRow& a, const ViewRow& b) { return a.index < b.index; });
  for (size_t k = 1; k < all.size(); ++k) {
    RIM_CHECK(all[k].id != all[k - 1].id) << "view '" << all[k].id << "' appears in two shards";
  }
  if (!fs::exists(out + "/area.json")) WriteAreaJson(out + "/area.json", *area, "merged from shards");
  WriteViewsCsv(out + "/views.csv", all);
  return static_cast<int64_t>(all.size());
}

ReferenceDb ReferenceDb::Open(const std::string& dir, bool require_coordinates) {
  ReferenceDb db;
  db.dir_ = dir;
  db.area_ = ReadAreaJson(dir + "/area.json");
  db.views_ = ReadViewsCsv(dir + "/views.csv");
  for (size_t i = 0; i < db.views_.size(); ++i) {
    const ViewRow& v = db.views_[i];
    RIM_CHECK(fs::exists(db.Path(v.image))) << "'" << dir << "/views.csv' row " << i + 2 << " (id " << v.id
                                             << "): image '" << v.image << "' is missing";
    RIM_CHECK(!require_coordinates || fs::exists(db.Path(v.coords))) << "'" << dir << "/views.csv' row " << i + 2 << " (id " << v.id
                                              << "): coordinate map '" << v.coords << "' is missing";
  }
  return db;
}

CoordinateMap ReferenceDb::LoadCoordinates(size_t i) const {
  RIM_CHECK(i < views_.size()) << "view index " << i << " out of range (" << views_.size() << " views)";
  return CoordinateMap::Read(Path(views_[i].coords));
}

}  // namespace rim
