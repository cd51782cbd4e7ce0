#include "data/dbbuild/build.h"

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <limits>
#include <map>
#include <optional>
#include <regex>
#include <sstream>

#include <signal.h>
#include <cerrno>

#include "data/core/check.h"
#include "data/core/fs.h"
#include "data/core/image_file.h"
#include "data/core/lock.h"
#include "data/core/progress.h"
#include "data/db/csv.h"

namespace rim {
namespace fs = std::filesystem;

void BuildOptions::Check() const {
  camera.Check();
  render.Check();
  RIM_CHECK(image_format == "jpg" || image_format == "png")
      << "image format must be jpg or png, got '" << image_format << "'";
  RIM_CHECK(jpeg_quality >= 1 && jpeg_quality <= 100) << "JPEG quality must be in [1, 100]";
  RIM_CHECK(depth_step_m > 0 && depth_step_m <= 0.01) << "depth step must be in (0, 1 cm]";
  RIM_CHECK(min_valid_fraction >= 0 && min_valid_fraction <= 1)
      << "min_valid_fraction must be in [0, 1]";
  RIM_CHECK(camera.width <= 16384 && camera.height <= 16384)
      << "image size " << camera.width << "x" << camera.height
      << " is too large (at most 16384 per side)";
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

ViewRow RowFor(const ViewSpec& s, const std::string& image, const std::string& coords,
               const PinholeCamera& cam, double valid_fraction) {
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

RenderedAs AsRendered(const CoordinateMap& m) {
  return {m.camera(), m.ecef_from_cam(), m.origin_ecef()};
}

// A .dropped marker records what was rendered: "valid_fraction f" then
// "view tx ty tz qw qx qy qz width height fx fy cx cy ox oy oz".
std::string DroppedMarker(double valid_fraction, const ViewSpec& s, const PinholeCamera& c,
                          const Eigen::Vector3d& origin) {
  const auto& t = s.ecef_from_cam.translation;
  const auto& q = s.ecef_from_cam.rotation;
  std::string out = "valid_fraction " + FormatDouble(valid_fraction) + "\nview";
  for (double v : {t.x(), t.y(), t.z(), q.w(), q.x(), q.y(), q.z(), double(c.width),
                   double(c.height), c.fx, c.fy, c.cx, c.cy, origin.x(), origin.y(), origin.z()})
    out += " " + FormatDouble(v);
  return out + "\n";
}

// The coordinate-map header a marker stands for (nullopt: an old marker without the view line).
std::optional<RenderedAs> MarkerHeader(const std::string& path) {
  std::istringstream in(ReadFileToString(path));
  std::string line;
  while (std::getline(in, line)) {
    if (line.rfind("view ", 0) != 0) continue;
    std::istringstream ls(line.substr(5));
    double v[16];
    for (double& x : v) RIM_CHECK(ls >> x) << "'" << path << "': unreadable view line";
    RenderedAs r;
    RIM_CHECK(v[7] >= 0 && v[7] <= 1e9 && v[8] >= 0 && v[8] <= 1e9)
        << "'" << path << "': bad size in the view line";
    r.camera.width = static_cast<int>(v[7]);
    r.camera.height = static_cast<int>(v[8]);
    r.camera.fx = v[9];
    r.camera.fy = v[10];
    r.camera.cx = v[11];
    r.camera.cy = v[12];
    r.ecef_from_cam =
        Rigid3d(Eigen::Quaterniond(v[3], v[4], v[5], v[6]), Eigen::Vector3d(v[0], v[1], v[2]));
    r.origin_ecef = Eigen::Vector3d(v[13], v[14], v[15]);
    return r;
  }
  return std::nullopt;
}

// Removes "<name>.tmp-<pid>" files (WriteFileAtomic's temporaries) of processes that no longer run.
int64_t RemoveStaleTempFiles(const fs::path& folder) {
  static const std::regex tmp(R"(.*\.tmp-(\d+))");
  int64_t removed = 0;
  std::error_code ec;
  if (!fs::is_directory(folder, ec)) return 0;
  for (const auto& e : fs::directory_iterator(folder)) {
    std::smatch m;
    const std::string name = e.path().filename().string();
    if (!e.is_regular_file(ec) || !std::regex_match(name, m, tmp)) continue;
    const long long pid = std::stoll(m[1].str());
    const bool dead = pid <= 0 || pid > std::numeric_limits<pid_t>::max() ||
                      (::kill(static_cast<pid_t>(pid), 0) != 0 && errno == ESRCH);
    if (dead && fs::remove(e.path(), ec)) ++removed;
  }
  return removed;
}

// The renderer of views[i] (made on first use; see BuildDatabaseInBlocks).
using RendererAt = std::function<const Renderer&(size_t)>;

BuildReport BuildDatabaseInto(const EnuFrame& area, const RendererAt& renderer_at,
                              const std::vector<ViewSpec>& views, const std::vector<size_t>& order,
                              const std::string& dir, const BuildOptions& o, BuildReport* report) {
  BuildReport& rep = *report;
  fs::create_directories(fs::path(dir) / "images");
  fs::create_directories(fs::path(dir) / "coords");
  for (const char* sub : {"", "images", "coords"})
    rep.stale_temp_removed += RemoveStaleTempFiles(fs::path(dir) / sub);
  const std::string area_path = dir + "/area.json";
  if (fs::exists(area_path) && !o.overwrite) {
    const EnuFrame old = ReadAreaJson(area_path);
    RIM_CHECK((old.origin_ecef() - area.origin_ecef()).norm() < 1e-6)
        << "'" << area_path << "' has another area origin than the mesh: refusing to mix databases "
        << "(--overwrite to start over)";
  } else {
    WriteAreaJson(area_path, area, "rendered by rim render");
  }
  // Is the view on disk (its coordinate map header, or a .dropped marker) the one requested?
  // Returns false when it differs and `overwrite` asks to render it again; throws otherwise.
  auto same_view = [&](const RenderedAs& head, const ViewSpec& s, const std::string& path) {
    try {
      CheckRenderedAs(head, RowFor(s, "", "", o.camera, 0), area.origin_ecef(), "'" + path + "'");
      return true;
    } catch (const Error& e) {
      if (o.overwrite) return false;
      RIM_FAIL() << "cannot resume: view " << s.id << " in '" << dir
                 << "' was rendered by another request (" << e.what()
                 << "); pass --overwrite to render such views again, or use another --out";
    }
    return false;
  };
  const auto start = std::chrono::steady_clock::now();
  std::vector<std::optional<ViewRow>> rows_at(views.size());  // manifest rows in view order
  ProgressBar bar(o.label, static_cast<int64_t>(views.size()), o.progress);
  const int64_t npix = static_cast<int64_t>(o.camera.width) * o.camera.height;
  for (const size_t index : order) {
    const ViewSpec& s = views[index];
    std::optional<ViewRow>& row = rows_at[index];
    const std::string image = "images/" + s.id + "." + o.image_format,
                      coords = "coords/" + s.id + ".rcm";
    const std::string image_path = dir + "/" + image, coords_path = dir + "/" + coords;
    const std::string dropped_path = dir + "/coords/" + s.id + ".dropped";
    if (fs::exists(dropped_path)) {
      const std::optional<RenderedAs> head =
          MarkerHeader(dropped_path);  // old markers: render again
      if (head && same_view(*head, s, dropped_path)) {
        ++rep.dropped;
        bar.Update(1, "resumed");
        continue;
      }
      fs::remove(dropped_path);
    }
    std::optional<CoordinateMap> head;
    if (fs::exists(coords_path) && fs::exists(image_path)) {
      try {
        // The whole map (a bit flip in its payload fails zlib's checksum) and the image's
        // structure (a truncated JPEG) are checked, not only the map's header.
        head = CoordinateMap::Read(coords_path);
        ProbeImageFile(image_path);
      } catch (const Error& e) {  // a damaged view: rendered again only when asked to
        RIM_CHECK(o.overwrite) << "cannot resume: view " << s.id << " in '" << dir
                               << "': " << e.what() << "; pass --overwrite to render it again";
        head.reset();
      }
    }
    if (head && same_view(AsRendered(*head), s, coords_path)) {
      row = RowFor(s, image, coords, o.camera, static_cast<double>(head->num_valid()) / npix);
      ++rep.resumed;
      rep.image_bytes += FileSize(image_path);
      rep.coord_bytes += FileSize(coords_path);
      rep.pixels += npix;
      bar.Update(1, "resumed");
      continue;
    }
    const RenderedView v = renderer_at(index).Render(o.camera, s.ecef_from_cam, o.render);
    ++rep.rendered;
    if (v.valid_fraction() < o.min_valid_fraction) {
      // A view of another request under this id (--overwrite) must not look complete later.
      fs::remove(coords_path);
      fs::remove(image_path);
      WriteFileAtomic(dropped_path,
                      DroppedMarker(v.valid_fraction(), s, o.camera, area.origin_ecef()));
      ++rep.dropped;
      bar.Update(1);
      continue;
    }
    const std::string jpg = EncodeImage(v, o);
    fs::remove(coords_path);  // an older view's map must not mark the new image complete
    WriteFileAtomic(image_path, jpg);
    const std::string cmap = CoordinateMap::FromDepth(o.camera, s.ecef_from_cam, area.origin_ecef(),
                                                      v.depth, o.depth_step_m)
                                 .Encode();
    WriteFileAtomic(coords_path, cmap);  // last: its presence marks the view complete
    rep.image_bytes += jpg.size();
    rep.coord_bytes += cmap.size();
    rep.pixels += npix;
    row = RowFor(s, image, coords, o.camera, v.valid_fraction());
    bar.Update(1);
  }
  bar.Finish();
  std::vector<ViewRow> rows;
  for (auto& r : rows_at)
    if (r) rows.push_back(std::move(*r));
  RIM_CHECK(!rows.empty() || o.allow_empty)
      << "rim " << o.label << ": no view was kept in '" << dir << "' (" << views.size()
      << " requested, " << rep.dropped << " dropped by the valid-pixel rule, min "
      << o.min_valid_fraction << "); nothing written to " << o.manifest
      << ": check the grid (--extent, --altitudes, --pitches) against the mesh, or pass "
         "--allow-empty";
  WriteViewsCsv(dir + "/" + o.manifest, rows);
  rep.kept = static_cast<int64_t>(rows.size());
  rep.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return rep;
}

BuildReport BuildLocked(const EnuFrame& area, const RendererAt& renderer_at,
                        const std::vector<ViewSpec>& views, const std::vector<size_t>& order,
                        const std::string& dir, const BuildOptions& o) {
  o.Check();
  const bool created = !fs::exists(dir);
  BuildReport rep;
  OutputLock lock;
  try {
    // One writer at a time: two renders into one folder mixed their views (issue 17).
    lock = OutputLock::Folder(dir, "rim " + o.label);
    return BuildDatabaseInto(area, renderer_at, views, order, dir, o, &rep);
  } catch (...) {
    // Nothing half-made: a folder this call created and in which no view was completed goes again.
    std::error_code ec;
    if (created && rep.rendered == 0 && rep.resumed == 0 && rep.dropped == 0)
      fs::remove_all(dir, ec);
    throw;
  }
}

}  // namespace

BuildReport BuildDatabase(const Renderer& renderer, const std::vector<ViewSpec>& views,
                          const std::string& dir, const BuildOptions& o) {
  std::vector<size_t> order(views.size());
  for (size_t i = 0; i < order.size(); ++i) order[i] = i;
  return BuildLocked(
      renderer.mesh().area, [&renderer](size_t) -> const Renderer& { return renderer; }, views,
      order, dir, o);
}

BuildReport BuildDatabaseInBlocks(const EnuFrame& area, const std::vector<ViewSpec>& views,
                                  const std::vector<int>& block_of, const SceneFactory& scene_for,
                                  const std::string& dir, const BuildOptions& o) {
  RIM_CHECK_EQ(block_of.size(), views.size()) << "one block per view";
  std::vector<size_t> order(views.size());
  for (size_t i = 0; i < order.size(); ++i) order[i] = i;
  std::stable_sort(order.begin(), order.end(),
                   [&](size_t a, size_t b) { return block_of[a] < block_of[b]; });
  std::unique_ptr<RenderScene> scene;
  int current = std::numeric_limits<int>::min();
  auto renderer_at = [&](size_t i) -> const Renderer& {
    if (!scene || block_of[i] != current) {
      scene.reset();  // the previous block's tiles go before the next block's come
      scene = scene_for(block_of[i]);
      RIM_CHECK(scene != nullptr) << "no scene for block " << block_of[i];
      RIM_CHECK((scene->mesh.area.origin_ecef() - area.origin_ecef()).norm() < 1e-6)
          << "block " << block_of[i] << " has another area origin";
      current = block_of[i];
    }
    return scene->renderer;
  };
  return BuildLocked(area, renderer_at, views, order, dir, o);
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
      RIM_CHECK(count < 0 || n == count)
          << "'" << e.path().string() << "' is a shard of " << n << ", others of " << count;
      count = n;
      RIM_CHECK(!shards.count(i)) << "shard " << i << " found twice: '" << shards[i].first
                                  << "' and '" << in << "'";
      shards[i] = {in, e.path().string()};
    }
  }
  RIM_CHECK_GT(count, 0) << "no views.shard-<i>-of-<n>.csv manifest in the input folders";
  for (int i = 0; i < count; ++i)
    RIM_CHECK(shards.count(i)) << "shard " << i << " of " << count << " is missing";
  const OutputLock lock =
      OutputLock::Folder(out, "rim render-merge");  // not while a shard renders there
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
  std::sort(all.begin(), all.end(),
            [](const ViewRow& a, const ViewRow& b) { return a.index < b.index; });
  for (size_t k = 1; k < all.size(); ++k) {
    RIM_CHECK(all[k].id != all[k - 1].id) << "view '" << all[k].id << "' appears in two shards";
  }
  if (!fs::exists(out + "/area.json"))
    WriteAreaJson(out + "/area.json", *area, "merged from shards");
  WriteViewsCsv(out + "/views.csv", all);
  return static_cast<int64_t>(all.size());
}

}  // namespace rim
