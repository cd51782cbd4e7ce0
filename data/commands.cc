#include "data/commands.h"

#include <CLI/CLI.hpp>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <ctime>
#include <filesystem>
#include <iostream>
#include <memory>
#include <sstream>
#include <thread>

#include "data/core/bench_group.h"
#include "data/core/check.h"
#include "data/core/cli_checks.h"
#include "data/core/cli_options.h"
#include "data/core/lock.h"
#include "data/core/paths.h"
#include "data/dbbuild/build.h"
#include "data/db/database.h"
#include "data/dbbuild/flight.h"
#include "data/db/pairs.h"
#include "data/photos/photos.h"
#include "data/db/queries.h"
#include "data/mesh/load.h"
#include "data/mesh/world.h"
#include "data/render/renderer.h"
#include "data/render/sampler.h"
#include "data/tiles/tileset.h"
#include "data/tiles/writer.h"

namespace rim {
namespace fs = std::filesystem;

namespace {

// Where a mesh comes from: a file (with an optional georeference JSON), a 3D Tiles tileset.json,
// or "synthetic:<area>".
struct MeshArgs {
  std::string mesh = "synthetic:urban";
  std::string georef;
  double world_size = 480;
  int world_variant = 0;
  uint64_t world_seed = 0;  // 0: the preset's seed
  double world_texel = 0.25;
  std::string origin;   // tilesets: LAT,LON,H (default: the root bounding volume's centre)
  double max_sse = 16;  // tilesets: screen-space error bound (px), CesiumJS's default

  const CLI::App* app = nullptr;  // the command, to tell given flags from defaults

  void Add(CLI::App* c, int default_variant = 0) {
    app = c;
    world_variant = default_variant;
    c->add_option("--mesh", mesh,
                  "mesh file (OBJ/PLY/glTF/GLB), 3D Tiles tileset.json, or "
                  "synthetic:<train|urban|park>")
        ->capture_default_str();
    c->add_option("--georef", georef,
                  "georeference JSON (default: <mesh stem>.georef.json beside the mesh)");
    c->add_option("--world-size", world_size, "synthetic world side (m)")->capture_default_str();
    c->add_option("--world-variant", world_variant, "synthetic appearance variant (0 = reference)")
        ->capture_default_str();
    c->add_option("--world-seed", world_seed, "synthetic layout seed (0 = preset)");
    c->add_option("--world-texel", world_texel, "synthetic ground texture resolution (m)")
        ->capture_default_str();
    c->add_option("--origin", origin,
                  "tileset: area origin LAT,LON,H (default: the root bounding volume's centre, a "
                  "region's at its minimum height)");
    c->add_option("--max-sse", max_sse,
                  "tileset: screen-space error bound (px) for the level of detail (CesiumJS's "
                  "default)")
        ->capture_default_str();
  }
  bool synthetic() const { return mesh.rfind("synthetic:", 0) == 0; }
  bool tileset() const { return !synthetic() && Tileset::IsTilesetPath(mesh); }
  WorldOptions World() const {
    WorldOptions o = WorldPreset(mesh.substr(10));
    o.size_m = world_size;
    o.variant = world_variant;
    o.texel_m = world_texel;
    if (world_seed) o.seed = world_seed;
    return o;
  }
  // The flags of the other kind of mesh are refused rather than ignored.
  void CheckFlags() const {
    if (!app) return;
    if (!tileset()) {
      for (const char* f : {"--origin", "--max-sse"})
        RIM_CHECK(app->count(f) == 0)
            << f << " applies to a 3D Tiles tileset.json, not to " << mesh;
    } else {
      RIM_CHECK(app->count("--georef") == 0)
          << "--georef applies to a mesh file, not to the tileset " << mesh
          << " (a tileset carries its georeference; --origin sets the area origin)";
      RIM_CHECK(max_sse > 0) << "--max-sse must be a positive number of pixels, got " << max_sse;
    }
    if (synthetic()) {
      RIM_CHECK(app->count("--georef") == 0) << "--georef applies to a mesh file, not to " << mesh
                                             << " (the synthetic world has its own origin)";
      return;
    }
    for (const char* f : {"--world-size", "--world-variant", "--world-seed", "--world-texel"})
      RIM_CHECK(app->count(f) == 0)
          << f << " applies to --mesh synthetic:<area>, not to the mesh file " << mesh;
  }
  std::optional<Geodetic> Origin() const {
    if (origin.empty()) return std::nullopt;
    std::vector<double> v;
    std::stringstream ss(origin);
    std::string item;
    while (std::getline(ss, item, ',')) {
      try {
        size_t used = 0;
        v.push_back(std::stod(item, &used));
        RIM_CHECK(used == item.size()) << "";
      } catch (...) {
        RIM_FAIL() << "--origin: '" << item << "' is not a number (expected LAT,LON,H)";
      }
    }
    RIM_CHECK(v.size() == 3) << "--origin needs LAT,LON,H, got '" << origin << "'";
    RIM_CHECK(std::isfinite(v[0]) && std::abs(v[0]) <= 90 && std::isfinite(v[1]) &&
              std::abs(v[1]) <= 180 && std::isfinite(v[2]) && std::abs(v[2]) < 1e5)
        << "--origin " << origin << " is not a place on the Earth (latitude in [-90, 90], "
        << "longitude in [-180, 180], height within 100 km)";
    return Geodetic{v[0], v[1], v[2]};
  }
  Tileset OpenTileset() const {
    CheckFlags();
    return Tileset::Open(mesh, Origin());
  }
  // Loads the mesh; a tileset at the level of detail `lod` asks for (default: the finest tiles
  // of the whole tileset).
  Mesh Load(const LodRequest& lod = {}) const {
    CheckFlags();
    if (synthetic()) return MakeSyntheticWorld(World());
    if (tileset()) {
      Tileset ts = OpenTileset();
      LodRequest r = lod;
      r.max_sse = max_sse;
      return ts.Load(r);
    }
    Georeference g;
    if (!georef.empty()) g = Georeference::FromJsonFile(georef);
    return LoadMesh(mesh, g);
  }
  // The files Load() reads (for the output/input check): the mesh and its georeference.
  std::vector<std::string> Inputs() const {
    if (synthetic()) return {};
    if (tileset()) return {mesh};
    const fs::path m(mesh);
    return {mesh, georef.empty() ? (m.parent_path() / (m.stem().string() + ".georef.json")).string()
                                 : georef};
  }
  // Half-size of the area (for default grid extents): the mesh's horizontal bounds.
  static double HalfExtent(const Mesh& m) { return HalfExtent(m.Bounds().cast<double>()); }
  static double HalfExtent(const Eigen::AlignedBox3d& b) {
    return std::min({-b.min().x(), b.max().x(), -b.min().y(), b.max().y()});
  }
};

struct CameraArgs {
  int width = 720, height = 480;
  double hfov = 60, focal = 0;
  const CLI::App* app = nullptr;
  void Add(CLI::App* c) {
    app = c;
    c->add_option("--width", width, "image width")->capture_default_str();
    c->add_option("--height", height, "image height")->capture_default_str();
    c->add_option("--hfov", hfov, "horizontal field of view (degrees)")->capture_default_str();
    c->add_option("--focal", focal, "focal length in pixels (overrides --hfov)");
  }
  PinholeCamera Camera() const {
    RIM_CHECK(!app || app->count("--focal") == 0 || app->count("--hfov") == 0)
        << "--focal and --hfov both set the focal length; give one";
    // Given values are used or refused, never replaced by a default (--focal -5 used --hfov).
    RIM_CHECK(width > 0 && height > 0)
        << "--width and --height must be positive, got " << width << "x" << height;
    RIM_CHECK(!app || app->count("--focal") == 0 || (std::isfinite(focal) && focal > 0))
        << "--focal must be a positive number of pixels, got " << focal;
    RIM_CHECK(std::isfinite(hfov) && hfov > 0 && hfov < 180)
        << "--hfov must be between 0 and 180 degrees, got " << hfov;
    return focal > 0 ? PinholeCamera::FromFocal(width, height, focal)
                     : PinholeCamera::FromHorizontalFov(width, height, hfov);
  }
};

std::vector<double> ParseList(const std::string& s, const char* what) {
  std::vector<double> out;
  std::stringstream ss(s);
  std::string item;
  while (std::getline(ss, item, ',')) {
    try {
      out.push_back(std::stod(item));
    } catch (...) {
      RIM_FAIL() << what << ": '" << item << "' is not a number";
    }
  }
  RIM_CHECK(!out.empty()) << what << " is empty";
  return out;
}

void PrintReport(const BuildReport& r, const std::string& dir) {
  std::cout << "views kept " << r.kept << " (rendered " << r.rendered << ", resumed " << r.resumed
            << ", dropped " << r.dropped << ") in " << r.seconds << " s";
  if (r.rendered > 0) std::cout << " = " << r.rendered / r.seconds << " views/s";
  std::cout << "\n";
  if (r.pixels > 0) {
    std::cout << "bytes/pixel: images " << static_cast<double>(r.image_bytes) / r.pixels
              << ", coordinate maps " << static_cast<double>(r.coord_bytes) / r.pixels
              << " (paper: 12)\n";
  }
  if (r.stale_temp_removed > 0) {
    std::cout << "removed " << r.stale_temp_removed
              << " temporary file(s) left by an interrupted run\n";
  }
  std::cout << "database: " << dir << "\n";
}

// ---- rim scene ----
void AddSceneCommand(CLI::App& app, const GlobalOptions& global) {
  auto* c = app.add_subcommand(
      "scene", "make a synthetic world (textured, georeferenced mesh and/or 3D Tiles tileset)");
  c->alias("world");
  auto area = std::make_shared<std::string>("urban");
  auto out = std::make_shared<std::string>(), tiles_out = std::make_shared<std::string>();
  auto args = std::make_shared<MeshArgs>();
  auto to = std::make_shared<TilesetWriteOptions>();
  auto no_draco = std::make_shared<bool>(false);
  c->add_option("--area", *area, "train | urban | park")->capture_default_str();
  c->add_option("--out", *out, "output folder (mesh.obj, mesh.mtl, textures, mesh.georef.json)");
  c->add_option("--tileset-out", *tiles_out,
                "also (or instead) write the world as a 3D Tiles tileset into this folder "
                "(tileset.json, tiles/: two levels of detail, REPLACE refinement)");
  c->add_option("--tile-grid", to->grid, "tileset: children per side under the coarse root")
      ->capture_default_str();
  c->add_option("--tile-format", to->format, "tileset: b3dm (3D Tiles 1.0) or glb (1.1)")
      ->capture_default_str();
  c->add_flag("--no-draco", *no_draco, "tileset: plain glTF buffers instead of Draco meshes");
  args->Add(c);
  c->callback([c, area, out, tiles_out, args, to, no_draco] {
    RIM_CHECK(!out->empty() || !tiles_out->empty())
        << "rim scene needs --out (a mesh) and/or --tileset-out (a tileset)";
    for (const char* f : {"--tile-grid", "--tile-format", "--no-draco"})
      RIM_CHECK(!tiles_out->empty() || c->count(f) == 0) << f << " applies to --tileset-out";
    to->draco = !*no_draco;
    to->Check();
    args->mesh = "synthetic:" + *area;
    std::vector<std::string> outputs;
    const fs::path dir(*out), tdir(*tiles_out);
    if (!out->empty())
      outputs.insert(outputs.end(), {(dir / "mesh.obj").string(), (dir / "mesh.mtl").string(),
                                     (dir / "mesh.georef.json").string()});
    if (!tiles_out->empty())
      outputs.insert(outputs.end(), {(tdir / "tileset.json").string(), (tdir / "tiles").string()});
    CheckOutputsAgainstInputs("rim scene", {}, outputs);
    // One writer per folder: two scenes into one folder mixed one world's mesh with the other's
    // textures (issue 30).
    OutputLock mesh_lock, tiles_lock;
    if (!out->empty()) mesh_lock = OutputLock::Folder(*out, "rim scene");
    if (!tiles_out->empty()) tiles_lock = OutputLock::Folder(*tiles_out, "rim scene");
    const Mesh m = args->Load();
    if (!out->empty()) {
      fs::create_directories(*out);
      SaveMeshObj(m, *out + "/mesh.obj");
      std::cout << "world '" << *area << "': " << m.vertices.size() << " vertices, "
                << m.faces.size() << " triangles, " << m.textures.size() << " textures -> " << *out
                << "/mesh.obj\n";
    }
    if (!tiles_out->empty()) {
      const TilesetWriteReport r = WriteTileset(m, *tiles_out, *to);
      std::cout << "tileset: " << r.tiles << " tiles (" << to->format
                << (to->draco ? ", Draco" : "") << "), " << r.bytes / 1e6
                << " MB, root geometric error " << r.root_geometric_error << " m -> " << *tiles_out
                << "/tileset.json\n";
    }
  });
}

// ---- rim render ----
void AddRenderCommand(CLI::App& app, const GlobalOptions& global) {
  auto* c = app.add_subcommand(
      "render", "render a grid reference database from a mesh or a 3D Tiles tileset");
  auto mesh = std::make_shared<MeshArgs>();
  auto cam = std::make_shared<CameraArgs>();
  auto out = std::make_shared<std::string>();
  auto preset = std::make_shared<std::string>("urbanscape");
  auto spacing = std::make_shared<double>(0), extent = std::make_shared<double>(0),
       roll = std::make_shared<double>(0);
  auto altitudes = std::make_shared<std::string>(), pitches = std::make_shared<std::string>(),
       yaws = std::make_shared<std::string>(), shard = std::make_shared<std::string>("0/1"),
       format = std::make_shared<std::string>("jpg");
  auto min_valid = std::make_shared<double>(0.5);
  auto overwrite = std::make_shared<bool>(false);
  mesh->Add(c);
  cam->Add(c);
  c->add_option("--out", *out, "database folder")->required();
  c->add_option("--preset", *preset, "grid preset: urbanscape | park")->capture_default_str();
  c->add_option("--spacing", *spacing, "grid spacing (m), overrides the preset");
  c->add_option("--extent", *extent,
                "half-size of the square grid around the origin (m); default: mesh bounds - 40 m");
  c->add_option("--altitudes", *altitudes, "comma-separated ellipsoidal heights (m)");
  c->add_option("--pitches", *pitches, "comma-separated pitches (deg)");
  c->add_option("--yaws", *yaws, "comma-separated yaws (deg)");
  c->add_option("--roll", *roll, "fixed roll (deg)");
  c->add_option("--min-valid", *min_valid, "drop views with a smaller fraction of valid pixels")
      ->capture_default_str();
  c->add_option("--format", *format, "jpg | png")->capture_default_str();
  c->add_option("--shard", *shard, "render slice i of n (i/n)")->capture_default_str();
  c->add_flag("--overwrite", *overwrite,
              "render again the views in --out that another request (pose, camera, area) "
              "rendered; without it "
              "such a resume is refused");
  auto allow_empty = std::make_shared<bool>(false);
  c->add_flag("--allow-empty", *allow_empty,
              "a database without views (all dropped, or an empty shard) is not an error");
  auto block = std::make_shared<double>(0), cache_mb = std::make_shared<double>(2048);
  c->add_option("--block", *block,
                "tileset: render in square blocks of this side (m), each with only the tiles its "
                "views see (0: the whole grid at once)")
      ->capture_default_str();
  c->add_option("--tile-cache-mb", *cache_mb,
                "tileset: decoded tiles kept between blocks (MB, least recently used dropped)")
      ->capture_default_str();
  c->callback([=, &global] {
    const Shard sh0 = Shard::Parse(*shard);
    CheckOutputsAgainstInputs(
        "rim render", mesh->Inputs(),
        {*out, *out + "/" + (sh0.count == 1 ? "views.csv" : "views." + sh0.Suffix() + ".csv"),
         *out + "/area.json"},
        {*out + "/images", *out + "/coords"});
    GridOptions g = *preset == "park" ? GridOptions::Park() : GridOptions::Urbanscape();
    RIM_CHECK(*preset == "park" || *preset == "urbanscape")
        << "unknown grid preset '" << *preset << "'";
    if (c->count("--spacing")) {  // 0 or -40 are refused, not replaced by the preset
      RIM_CHECK(std::isfinite(*spacing) && *spacing > 0)
          << "--spacing must be a positive distance (m), got " << *spacing;
      g.spacing_m = *spacing;
    }
    RIM_CHECK(c->count("--extent") == 0 || (std::isfinite(*extent) && *extent > 0))
        << "--extent must be a positive half-size (m), got " << *extent;
    RIM_CHECK(std::isfinite(*min_valid) && *min_valid >= 0 && *min_valid <= 1)
        << "--min-valid must be a fraction in [0, 1], got " << *min_valid;
    if (!altitudes->empty()) g.altitudes_m = ParseList(*altitudes, "--altitudes");
    if (!pitches->empty()) g.pitches_deg = ParseList(*pitches, "--pitches");
    if (!yaws->empty()) g.yaws_deg = ParseList(*yaws, "--yaws");
    g.roll_deg = *roll;
    const PinholeCamera camera = cam->Camera();
    RIM_CHECK(mesh->tileset() || (c->count("--block") == 0 && c->count("--tile-cache-mb") == 0))
        << "--block and --tile-cache-mb apply to a 3D Tiles tileset.json, not to " << mesh->mesh;
    RIM_CHECK(std::isfinite(*block) && *block >= 0)
        << "--block must be a non-negative size (m; 0 = the whole grid at once), got " << *block;
    RIM_CHECK(std::isfinite(*cache_mb) && *cache_mb > 0)
        << "--tile-cache-mb must be a positive size, got " << *cache_mb;
    BuildOptions o;
    o.camera = camera;
    o.render.threads = global.threads;
    o.image_format = *format;
    o.min_valid_fraction = *min_valid;
    o.progress = !global.quiet;
    const Shard sh = Shard::Parse(*shard);
    o.manifest = sh.count == 1 ? "views.csv" : "views." + sh.Suffix() + ".csv";
    o.overwrite = *overwrite;
    o.allow_empty = *allow_empty;
    double half = *extent;
    if (mesh->tileset()) {
      // The tiles the grid's views need, at the level of detail their lowest altitude asks for.
      auto ts = std::make_shared<Tileset>(mesh->OpenTileset());
      if (half <= 0) half = MeshArgs::HalfExtent(ts->RootBounds()) - 40;
      RIM_CHECK(half > 0) << "grid extent must be positive (the tileset's root volume is "
                          << "smaller than the 40 m margin; pass --extent)";
      g.x_min = g.y_min = -half;
      g.x_max = g.y_max = half;
      const auto views = SelectShard(GridViews(ts->area(), g), sh);
      spdlog::info("rendering {} views (shard {}/{}) into {}", views.size(), sh.index, sh.count,
                   *out);
      // Blocks of --block metres, each with the tiles its views see; one block without it.
      const double side = *block > 0 ? *block : 2 * half + 1;
      const int per_row = static_cast<int>(std::ceil((2 * half + 1e-6) / side)) + 1;
      std::vector<int> block_of(views.size(), 0);
      auto poses = std::make_shared<std::map<int, std::vector<Rigid3d>>>();
      for (size_t i = 0; i < views.size(); ++i) {
        const Eigen::Vector3d p = ts->area().EcefToEnu(views[i].ecef_from_cam.translation);
        const int bx =
            std::clamp(static_cast<int>(std::floor((p.x() + half) / side)), 0, per_row - 1);
        const int by =
            std::clamp(static_cast<int>(std::floor((p.y() + half) / side)), 0, per_row - 1);
        block_of[i] = by * per_row + bx;
        (*poses)[block_of[i]].push_back(views[i].ecef_from_cam);
      }
      auto cache = std::make_shared<TileCache>(static_cast<uint64_t>(*cache_mb * 1e6));
      const int threads = global.threads;
      const double ground_z = ts->RootBounds().min().z(), max_sse = mesh->max_sse;
      // The level of detail and the area of a block's views: the lowest view asks for it.
      const SceneFactory scene_for = [=](int b) {
        const LodRequest r = LodForViews(ts->area(), ground_z, poses->at(b), camera, max_sse);
        return std::make_unique<RenderScene>(ts->Load(r, nullptr, cache.get()), threads);
      };
      PrintReport(BuildDatabaseInBlocks(ts->area(), views, block_of, scene_for, *out, o), *out);
      if (*block > 0)
        std::cout << "tile cache: " << cache->hits() << " hits, " << cache->misses() << " reads, "
                  << cache->bytes() / 1e6 << " MB held at the end\n";
      return;
    }
    const Mesh m = mesh->Load();
    if (half <= 0) half = MeshArgs::HalfExtent(m) - 40;
    RIM_CHECK(half > 0) << "grid extent must be positive";
    g.x_min = g.y_min = -half;
    g.x_max = g.y_max = half;
    const auto views = SelectShard(GridViews(m.area, g), sh);
    spdlog::info("rendering {} views (shard {}/{}) into {}", views.size(), sh.index, sh.count,
                 *out);
    const Renderer renderer(m, global.threads);
    PrintReport(BuildDatabase(renderer, views, *out, o), *out);
  });
}

// ---- rim render-merge ----
void AddRenderMergeCommand(CLI::App& app, const GlobalOptions& global) {
  auto* c =
      app.add_subcommand("render-merge", "join shard manifests (and files) into one database");
  auto out = std::make_shared<std::string>();
  auto in = std::make_shared<std::vector<std::string>>();
  c->add_option("--out", *out, "database folder")->required();
  c->add_option("--in", *in, "shard folders (default: --out)");
  c->callback([out, in] {
    std::vector<std::string> inputs = *in;
    if (inputs.empty()) inputs.push_back(*out);
    std::vector<std::string> read;  // the shard manifests and area origins
    for (const auto& dir : inputs) {
      read.push_back(dir + "/area.json");
      std::error_code ec;
      for (const auto& e : fs::directory_iterator(dir, ec))
        if (e.path().filename().string().rfind("views.shard-", 0) == 0)
          read.push_back(e.path().string());
    }
    CheckOutputsAgainstInputs("rim render-merge", read, {*out + "/views.csv"});
    std::cout << "merged " << MergeShards(inputs, *out) << " views into " << *out << "/views.csv\n";
  });
}

// ---- rim positives ----
void AddPositivesCommand(CLI::App& app, const GlobalOptions& global) {
  auto* c =
      app.add_subcommand("positives", "render pose-near positives around the poses of a query set");
  auto mesh = std::make_shared<MeshArgs>();
  auto cam = std::make_shared<CameraArgs>();
  auto out = std::make_shared<std::string>(), queries = std::make_shared<std::string>();
  auto po = std::make_shared<PositiveOptions>();
  mesh->Add(c);
  cam->Add(c);
  c->add_option("--queries", *queries, "queries.csv with ground-truth poses")->required();
  c->add_option("--out", *out, "output folder (a database of positives)")->required();
  c->add_option("--count", po->count, "positives per query")->capture_default_str();
  c->add_option("--max-horizontal", po->max_horizontal_m, "m")->capture_default_str();
  c->add_option("--max-vertical", po->max_vertical_m, "m")->capture_default_str();
  c->add_option("--max-yaw", po->max_yaw_deg, "deg")->capture_default_str();
  c->add_option("--max-pitch", po->max_pitch_deg, "deg")->capture_default_str();
  c->add_option("--max-roll", po->max_roll_deg, "deg")->capture_default_str();
  AddSeedOption(c, po->seed, "the positives' random offsets");
  c->callback([=, &global] {
    std::vector<std::string> inputs = mesh->Inputs();
    inputs.push_back(*queries);
    CheckOutputsAgainstInputs("rim positives", inputs,
                              {*out, *out + "/views.csv", *out + "/area.json"});
    const auto rows = ReadQueriesCsv(*queries);
    std::vector<ViewSpec> views;
    for (size_t i = 0; i < rows.size(); ++i) {
      RIM_CHECK(rows[i].ecef_from_cam)
          << "'" << *queries << "': query " << rows[i].id << " has no ground-truth pose";
      const auto pos =
          PoseNearViews(*rows[i].ecef_from_cam, rows[i].id, static_cast<int64_t>(i), *po);
      views.insert(views.end(), pos.begin(), pos.end());
    }
    Mesh m;
    if (mesh->tileset() && !views.empty()) {
      // The tiles the positives see, at the level of detail the lowest of them asks for.
      Tileset ts = mesh->OpenTileset();
      std::vector<Rigid3d> poses;
      for (const ViewSpec& v : views) poses.push_back(v.ecef_from_cam);
      m = ts.Load(
          LodForViews(ts.area(), ts.RootBounds().min().z(), poses, cam->Camera(), mesh->max_sse));
    } else {
      m = mesh->Load();
    }
    BuildOptions o;
    o.camera = cam->Camera();
    o.render.threads = global.threads;
    o.progress = !global.quiet;
    o.min_valid_fraction = 0;
    o.label = "positives";
    const Renderer renderer(m, global.threads);
    PrintReport(BuildDatabase(renderer, views, *out, o), *out);
  });
}

// ---- rim queries ----
void AddQueriesCommand(CLI::App& app, const GlobalOptions& global) {
  auto* c = app.add_subcommand(
      "queries", "simulate a UAV flight over a (variant) world: query images + GT poses");
  c->alias("simulate-flight");
  auto mesh = std::make_shared<MeshArgs>();
  auto fo = std::make_shared<FlightOptions>();
  auto cam = std::make_shared<CameraArgs>();
  auto out = std::make_shared<std::string>();
  mesh->Add(c, 1);
  cam->width = 640;
  cam->height = 480;
  cam->hfov = 70;
  cam->Add(c);
  c->add_option("--out", *out, "query set folder")->required();
  c->add_option("--num", fo->num_images, "number of images")->capture_default_str();
  AddSeedOption(c, fo->seed, "the trajectory and the degradations");
  c->add_option("--alt-min", fo->altitude_min_m, "m (ellipsoidal)")->capture_default_str();
  c->add_option("--alt-max", fo->altitude_max_m, "m (ellipsoidal)")->capture_default_str();
  c->add_option("--pitch-min", fo->pitch_min_deg, "deg")->capture_default_str();
  c->add_option("--pitch-max", fo->pitch_max_deg, "deg")->capture_default_str();
  c->callback([=, &global] {
    CheckOutputsAgainstInputs("rim queries", mesh->Inputs(), {*out, *out + "/queries.csv"}, {});
    const Mesh m = mesh->Load();
    fo->camera = cam->Camera();
    fo->progress = !global.quiet;
    const Renderer renderer(m, global.threads);
    const auto rows = SimulateFlight(renderer, MeshArgs::HalfExtent(m), *out, *fo);
    std::cout << rows.size() << " query images with ground truth -> " << *out << "/queries.csv\n";
  });
}

// ---- rim pairs ----
void AddPairsCommand(CLI::App& app, const GlobalOptions& global) {
  auto* c = app.add_subcommand(
      "pairs", "overlapping view pairs with ground-truth correspondences (teacher training)");
  auto dbs = std::make_shared<std::vector<std::string>>(),
       queries = std::make_shared<std::vector<std::string>>();
  auto out = std::make_shared<std::string>();
  auto po = std::make_shared<PairOptions>();
  auto no_ref_pairs = std::make_shared<bool>(false);
  c->add_option("--db", *dbs,
                "reference database folder(s): reference-reference pairs, partners of the queries")
      ->required();
  c->add_option("--queries", *queries,
                "query set(s) (queries.csv with coords/ from rim queries): query-reference pairs");
  c->add_flag("--no-ref-pairs", *no_ref_pairs, "only query-reference pairs");
  auto allow_empty = std::make_shared<bool>(false);
  c->add_flag("--allow-empty", *allow_empty,
              "no pair is not an error (an empty pairs file is written)");
  c->add_option("--out", *out, "pairs file (.csv)")->required();
  c->add_option("--min-overlap", po->min_overlap, "smaller of both visible fractions, lower bound")
      ->capture_default_str();
  c->add_option("--max-overlap", po->max_overlap, "upper bound")->capture_default_str();
  c->add_option("--min-angle", po->min_angle_deg, "relative rotation, lower bound (deg)")
      ->capture_default_str();
  c->add_option("--max-angle", po->max_angle_deg, "relative rotation, upper bound (deg)")
      ->capture_default_str();
  c->add_option("--min-distance", po->min_distance_m, "camera-centre distance, lower bound (m)")
      ->capture_default_str();
  c->add_option("--max-distance", po->max_distance_m, "camera-centre distance, upper bound (m)")
      ->capture_default_str();
  c->add_option("--per-view", po->max_pairs_per_view,
                "at most this many pairs per first view (0: all)")
      ->capture_default_str();
  c->add_option("--max-pairs", po->max_pairs, "at most this many pairs in total (0: all)")
      ->capture_default_str();
  c->add_option("--overlap-width", po->overlap_width,
                "width of the coarse depth maps for the overlap")
      ->capture_default_str();
  AddSeedOption(c, po->seed, "the caps' random choice");
  c->callback([=, &global] {
    std::vector<std::string> inputs, trees;
    for (const auto& d : *dbs) {
      const auto r = DatabaseInputs(d, &trees);
      inputs.insert(inputs.end(), r.begin(), r.end());
    }
    for (const auto& q : *queries) {  // a query set: its queries.csv, or its folder
      const bool file = fs::path(q).extension() == ".csv";
      const auto r = DatabaseInputs(file ? fs::path(q).parent_path().string() : q, &trees);
      inputs.insert(inputs.end(), r.begin(), r.end());
      inputs.push_back(q);
    }
    CheckOutputsAgainstInputs("rim pairs", inputs, {*out}, trees);
    po->progress = !global.quiet;
    std::vector<PairView> refs, qs;
    for (const auto& d : *dbs) {
      auto v = DatabasePairViews(d);
      refs.insert(refs.end(), v.begin(), v.end());
    }
    for (const auto& q : *queries) {
      auto v = QueryPairViews(q);
      qs.insert(qs.end(), v.begin(), v.end());
    }
    RIM_CHECK(!*no_ref_pairs || !qs.empty()) << "--no-ref-pairs needs --queries";
    const OutputLock lock = OutputLock::File(*out, "rim pairs");
    std::vector<PairRow> rows;
    auto run = [&](const std::vector<PairView>& first, const std::vector<PairView>& second,
                   bool same, const char* what) {
      PairReport rep;
      const auto pairs = SamplePairs(first, second, same, *po, &rep);
      const auto r = MakePairRows(first, second, pairs);
      rows.insert(rows.end(), r.begin(), r.end());
      std::cout << what << ": " << rep.candidates << " candidates, " << rep.within_gap
                << " within the viewpoint gap, " << rep.within_overlap
                << " within the overlap bounds, " << pairs.size() << " kept (" << rep.seconds
                << " s)\n";
    };
    if (!*no_ref_pairs) run(refs, refs, true, "reference-reference");
    if (!qs.empty()) run(qs, refs, false, "query-reference");
    RIM_CHECK(!rows.empty() || *allow_empty)
        << "rim pairs: no pair satisfies the bounds (overlap " << po->min_overlap << "-"
        << po->max_overlap << ", angle " << po->min_angle_deg << "-" << po->max_angle_deg
        << " deg, distance " << po->min_distance_m << "-" << po->max_distance_m
        << " m); nothing written to '" << *out << "' (--allow-empty writes an empty file)";
    WritePairsCsv(*out, rows);
    double mean = 0;
    for (const auto& r : rows) mean += r.overlap / std::max<size_t>(1, rows.size());
    std::cout << rows.size() << " pairs (mean overlap " << mean << ") -> " << *out << "\n";
  });
}

// ---- rim import-queries ----
void AddImportQueriesCommand(CLI::App& app, const GlobalOptions& global) {
  auto* c = app.add_subcommand(
      "import-queries",
      "make queries.csv from a CrossLoc/EPFL folder, a DJI-style CSV or a folder of drone photos");
  auto crossloc = std::make_shared<std::string>(), split = std::make_shared<std::string>("test"),
       origin = std::make_shared<std::string>("0,0,0"), dji = std::make_shared<std::string>(),
       photos = std::make_shared<std::string>(), geoid = std::make_shared<std::string>(),
       out = std::make_shared<std::string>();
  auto cam = std::make_shared<CameraArgs>();
  auto alt_offset = std::make_shared<double>(0), vertical_offset = std::make_shared<double>(0);
  auto require_pose = std::make_shared<bool>(false);
  c->add_option("--crossloc", *crossloc, "CrossLoc dataset folder");
  c->add_option("--split", *split, "CrossLoc split folder")->capture_default_str();
  c->add_option("--origin", *origin, "ECEF origin of the CrossLoc poses (x,y,z)")
      ->capture_default_str();
  c->add_option("--dji", *dji, "DJI-style CSV (image,lat,lon,alt,yaw,pitch,roll[,fx|hfov_deg])");
  c->add_option("--photos", *photos,
                "folder of drone JPEGs: pose and intrinsics from their EXIF/XMP (docs/photos.md)");
  c->add_option("--out", *out,
                "queries.csv to write (DJI, photos: default beside the CSV / in the photo folder; "
                "CrossLoc writes <dir>/queries.csv)");
  c->add_option("--alt-offset", *alt_offset, "added to DJI altitudes (m)");
  c->add_option("--vertical-offset", *vertical_offset,
                "photos: added to every height (m), after --geoid");
  c->add_option("--geoid", *geoid,
                "photos: GeographicLib geoid grid (e.g. egm96-5.pgm) turning heights above the "
                "geoid into ellipsoidal ones");
  c->add_flag("--require-pose", *require_pose,
              "photos: refuse a photo without a pose instead of importing it unposed");
  cam->Add(c);
  c->callback([=] {
    const int kinds = !crossloc->empty() + !dji->empty() + !photos->empty();
    RIM_CHECK(kinds <= 1)
        << "rim import-queries: --crossloc, --dji and --photos exclude each other";
    RIM_CHECK(kinds == 1) << "rim import-queries: pass --crossloc, --dji or --photos";
    const std::string kind = !crossloc->empty() ? "--crossloc"
                             : !dji->empty()    ? "--dji"
                                                : "--photos";
    // Which input takes each flag: a flag of another input is refused, never ignored.
    const std::vector<std::pair<const char*, std::vector<std::string>>> uses = {
        {"--split", {"--crossloc"}},
        {"--origin", {"--crossloc"}},
        {"--out", {"--dji", "--photos"}},
        {"--alt-offset", {"--dji"}},
        {"--width", {"--dji"}},
        {"--height", {"--dji"}},
        {"--hfov", {"--dji", "--photos"}},
        {"--focal", {"--dji", "--photos"}},
        {"--vertical-offset", {"--photos"}},
        {"--geoid", {"--photos"}},
        {"--require-pose", {"--photos"}}};
    for (const auto& [flag, kinds_of_flag] : uses) {
      if (c->count(flag) == 0 ||
          std::find(kinds_of_flag.begin(), kinds_of_flag.end(), kind) != kinds_of_flag.end())
        continue;
      std::string list;
      for (size_t i = 0; i < kinds_of_flag.size(); ++i)
        list += (i ? " and " : "") + kinds_of_flag[i];
      RIM_FAIL() << "rim import-queries: " << flag << " applies to " << list << " only"
                 << (kind == "--crossloc" ? " (CrossLoc brings its intrinsics and writes "
                                            "<dir>/queries.csv)"
                     : kind == "--photos" ? " (photos bring their size, and their pose in "
                                            "their metadata)"
                                          : "");
    }
    if (!crossloc->empty()) {
      CheckOutputsAgainstInputs("rim import-queries", {*crossloc},
                                {(fs::path(*crossloc) / "queries.csv").string()},
                                {(fs::path(*crossloc) / *split).string()});
      const auto o = ParseList(*origin, "--origin");
      RIM_CHECK(o.size() == 3) << "--origin needs x,y,z";
      // The lock only once the folder is known (it would make a missing one).
      const OutputLock lock = fs::is_directory(*crossloc)
                                  ? OutputLock::File((fs::path(*crossloc) / "queries.csv").string(),
                                                     "rim import-queries")
                                  : OutputLock();
      const auto rows = ImportCrossLoc(*crossloc, *split, {o[0], o[1], o[2]});
      std::cout << rows.size() << " queries -> " << *crossloc << "/queries.csv\n";
    } else if (!dji->empty()) {
      const std::string path =
          out->empty() ? (fs::path(*dji).parent_path() / "queries.csv").string() : *out;
      CheckOutputsAgainstInputs("rim import-queries", {*dji}, {path});
      const auto rows = ImportDjiCsv(*dji, cam->Camera(), *alt_offset);  // checks every row
      // Locked once the input is read (a lock on a missing folder would make it).
      const OutputLock lock = OutputLock::File(path, "rim import-queries");
      WriteQueriesCsv(path, rows);
      std::cout << rows.size() << " queries -> " << path << "\n";
    } else {
      PhotoImportOptions po;
      po.vertical_offset_m = *vertical_offset;
      po.geoid_file = *geoid;
      po.require_pose = *require_pose;
      cam->Camera();  // checks --focal / --hfov
      if (c->count("--focal")) po.fallback_focal_px = cam->focal;
      if (c->count("--hfov")) po.fallback_hfov_deg = cam->hfov;
      const std::string path = out->empty() ? (fs::path(*photos) / "queries.csv").string() : *out;
      std::vector<std::string> read = {*photos, *geoid};
      std::error_code ec;
      for (const auto& e : fs::directory_iterator(*photos, ec))  // the photos themselves
        if (e.is_regular_file(ec) && e.path().extension() != ".csv")
          read.push_back(e.path().string());
      CheckOutputsAgainstInputs("rim import-queries", read, {path});
      const PhotoImport r = ImportPhotos(*photos, path, po);
      CheckImportedQueries(r.rows, "'" + *photos + "'");  // ids, paths, heights
      const OutputLock lock = OutputLock::File(path, "rim import-queries");
      for (const std::string& u : r.unposed)
        spdlog::warn(
            "unposed query (rim localize localizes it; rim eval and training need a "
            "pose): {}",
            u);
      WriteQueriesCsv(path, r.rows);
      std::cout << r.rows.size() << " queries (" << r.position_from_xmp << " posed from DJI XMP, "
                << r.position_from_exif << " from EXIF GPS, " << r.unposed.size() << " unposed) -> "
                << path << "\n";
    }
  });
}

// ---- rim bench render ----
void AddBenchRenderCommand(CLI::App* bench, const GlobalOptions& global) {
  auto* c = bench->add_subcommand(
      "render", "views/s of the renderer (RGB + depth + coordinates) and bytes/view");
  auto mesh = std::make_shared<MeshArgs>();
  auto cam = std::make_shared<CameraArgs>();
  auto n = std::make_shared<int>(40);
  auto out = std::make_shared<std::string>();
  mesh->Add(c);
  cam->Add(c);
  c->add_option("--views", *n, "number of views")->capture_default_str();
  c->add_option("--out", *out, "database folder for the write benchmark (default: a temp folder)");
  c->callback([=, &global] {
    RefuseBenchGroupOptions(*c);
    CheckOutputsAgainstInputs("rim bench render", mesh->Inputs(), {*out});
    if (!out->empty()) {  // --out is removed first: never a database, nor a folder of an input
      CheckOutputsAreNotDatabaseFiles("rim bench render", {*out + "/views.csv"});
      for (const std::string& in : mesh->Inputs()) {
        const fs::path o = fs::weakly_canonical(fs::absolute(*out)),
                       i = fs::weakly_canonical(fs::absolute(in));
        const fs::path rel = i.lexically_relative(o);
        RIM_CHECK(rel.empty() || *rel.begin() == "..")
            << "rim bench render: --out '" << *out << "' is removed before writing, and holds its "
            << "input '" << in << "'; choose another folder";
      }
    }
    const Mesh m = mesh->Load();
    const Renderer renderer(m, global.threads);
    GridOptions g = GridOptions::Urbanscape();
    const double half = MeshArgs::HalfExtent(m) - 60;
    g.x_min = g.y_min = -half;
    g.x_max = g.y_max = half;
    g.spacing_m = std::max(20.0, 2 * half / 6);
    auto views = GridViews(m.area, g);
    if (static_cast<int>(views.size()) > *n) views.resize(*n);
    const PinholeCamera camera = cam->Camera();
    RenderOptions ro;
    ro.threads = global.threads;
    const auto t0 = std::chrono::steady_clock::now();
    const std::clock_t c0 = std::clock();
    int64_t valid = 0;
    for (const auto& v : views) valid += renderer.Render(camera, v.ecef_from_cam, ro).num_valid;
    const double render_s =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    const double render_cpu_s = static_cast<double>(std::clock() - c0) / CLOCKS_PER_SEC;
    const std::string dir =
        out->empty() ? (fs::temp_directory_path() / "rim-bench-render").string() : *out;
    fs::remove_all(dir);
    BuildOptions o;
    o.camera = camera;
    o.render = ro;
    o.progress = false;
    o.min_valid_fraction = 0;
    const BuildReport rep = BuildDatabase(renderer, views, dir, o);
    std::cout << "mesh: " << m.faces.size() << " triangles; " << views.size() << " views at "
              << camera.width << "x" << camera.height << ", threads "
              << (global.threads > 0 ? global.threads : (int)std::thread::hardware_concurrency())
              << "\n";
    std::cout
        << "render only (RGB + depth + ECEF map): " << views.size() / render_s << " views/s, valid "
        << 100.0 * valid / (static_cast<double>(views.size()) * camera.width * camera.height)
        << "%; CPU " << render_cpu_s / views.size() * 1e3 << " ms/view ("
        << views.size() / render_cpu_s
        << " views per CPU-second; wall rate is lower when other processes share the cores)\n";
    std::cout << "render + JPEG + coordinate map + atomic writes: " << rep.kept / rep.seconds
              << " views/s\n";
    std::cout << "bytes/view: image " << rep.image_bytes / std::max<int64_t>(1, rep.kept)
              << ", coordinate map " << rep.coord_bytes / std::max<int64_t>(1, rep.kept) << " ("
              << static_cast<double>(rep.coord_bytes) / rep.pixels
              << " B/px; paper 12 B/px = " << 12 * camera.width * camera.height << " B/view)\n";
  });
}

}  // namespace

void AddDataCommands(CLI::App& app, const GlobalOptions& global) {
  AddSceneCommand(app, global);
  AddRenderCommand(app, global);
  AddRenderMergeCommand(app, global);
  AddPositivesCommand(app, global);
  AddQueriesCommand(app, global);
  AddPairsCommand(app, global);
  AddImportQueriesCommand(app, global);
  AddBenchRenderCommand(BenchGroup(app), global);  // rim bench render
  RequireFiniteFloats(app);  // no inf or NaN in any float option (data/core/cli_checks.h)
}

}  // namespace rim
