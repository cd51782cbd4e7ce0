#include "data/tiles/writer.h"

#include <draco/compression/encode.h>
#include <draco/mesh/triangle_soup_mesh_builder.h>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <map>
#include <set>

#include "data/core/check.h"
#include "data/core/fs.h"

namespace rim {
namespace fs = std::filesystem;
using json = nlohmann::json;

void TilesetWriteOptions::Check() const {
  RIM_CHECK(grid >= 1 && grid <= 64) << "tile grid must be in [1, 64] per side, got " << grid;
  RIM_CHECK(format == "b3dm" || format == "glb")
      << "tile format must be b3dm or glb, got '" << format << "'";
  RIM_CHECK(jpeg_quality >= 1 && jpeg_quality <= 100)
      << "JPEG quality must be in [1, 100], got " << jpeg_quality;
  RIM_CHECK(coarse_factor >= 1 && coarse_factor <= 64)
      << "coarse texture factor must be in [1, 64], got " << coarse_factor;
}

namespace {

std::string Jpeg(const Texture& t, int quality) {
  cv::Mat rgb(t.height, t.width, CV_8UC3, const_cast<uint8_t*>(t.rgb.data())), bgr;
  cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
  std::vector<uchar> buf;
  RIM_CHECK(cv::imencode(".jpg", bgr, buf, {cv::IMWRITE_JPEG_QUALITY, quality}))
      << "cannot encode a " << t.width << "x" << t.height << " texture as JPEG";
  return std::string(buf.begin(), buf.end());
}

Texture Crop(const Texture& t, int x0, int y0, int w, int h) {
  Texture c;
  c.width = w;
  c.height = h;
  c.rgb.resize(static_cast<size_t>(w) * h * 3);
  for (int r = 0; r < h; ++r)
    std::memcpy(&c.rgb[static_cast<size_t>(r) * w * 3],
                &t.rgb[(static_cast<size_t>(y0 + r) * t.width + x0) * 3],
                static_cast<size_t>(w) * 3);
  return c;
}

Texture Downsample(const Texture& t, int factor) {
  const int w = std::max(1, t.width / factor), h = std::max(1, t.height / factor);
  cv::Mat src(t.height, t.width, CV_8UC3, const_cast<uint8_t*>(t.rgb.data())), dst;
  cv::resize(src, dst, cv::Size(w, h), 0, 0, cv::INTER_AREA);
  Texture d;
  d.width = w;
  d.height = h;
  d.rgb.assign(dst.data, dst.data + dst.total() * 3);
  return d;
}

// glTF y-up from the tile's z-up: (x, y, z) -> (x, z, -y).
Eigen::Vector3d ToYUp(const Eigen::Vector3d& p) { return {p.x(), p.z(), -p.y()}; }

// A GLB under construction: the JSON document and its binary chunk.
class Glb {
 public:
  Glb() {
    doc_["asset"] = {{"version", "2.0"}, {"generator", "rim scene --tileset-out"}};
    for (const char* k : {"buffers", "bufferViews", "accessors", "images", "textures", "samplers",
                          "materials", "meshes", "nodes"})
      doc_[k] = json::array();
    doc_["samplers"].push_back({{"wrapS", 10497}, {"wrapT", 10497}});  // REPEAT
    doc_["scene"] = 0;
  }
  int View(const void* data, size_t n) {
    while (bin_.size() % 4) bin_.push_back('\0');
    const size_t at = bin_.size();
    bin_.append(static_cast<const char*>(data), n);
    doc_["bufferViews"].push_back({{"buffer", 0}, {"byteOffset", at}, {"byteLength", n}});
    return static_cast<int>(doc_["bufferViews"].size()) - 1;
  }
  int Accessor(int view, int component, size_t count, const char* type, const json& extra = {}) {
    json a = {{"componentType", component}, {"count", count}, {"type", type}};
    if (view >= 0) a["bufferView"] = view;
    for (auto& [k, v] : extra.items()) a[k] = v;
    doc_["accessors"].push_back(a);
    return static_cast<int>(doc_["accessors"].size()) - 1;
  }
  int Texture(const json& image) {
    doc_["images"].push_back(image);
    doc_["textures"].push_back(
        {{"source", static_cast<int>(doc_["images"].size()) - 1}, {"sampler", 0}});
    return static_cast<int>(doc_["textures"].size()) - 1;
  }
  int Material(const std::string& name, const Eigen::Vector3f& color, int texture) {
    json pbr = {{"baseColorFactor", {color.x(), color.y(), color.z(), 1.0}},
                {"metallicFactor", 0.0},
                {"roughnessFactor", 1.0}};
    if (texture >= 0) pbr["baseColorFactor"] = {1.0, 1.0, 1.0, 1.0};
    if (texture >= 0) pbr["baseColorTexture"] = {{"index", texture}};
    doc_["materials"].push_back({{"name", name}, {"pbrMetallicRoughness", pbr}});
    return static_cast<int>(doc_["materials"].size()) - 1;
  }
  json& doc() { return doc_; }
  std::string& bin() { return bin_; }

  std::string Finish() {
    while (bin_.size() % 4) bin_.push_back('\0');
    doc_["buffers"].push_back({{"byteLength", bin_.size()}});
    std::string js = doc_.dump();
    while (js.size() % 4) js.push_back(' ');
    std::string out;
    auto u32 = [&out](uint32_t v) { out.append(reinterpret_cast<const char*>(&v), 4); };
    out.append("glTF");
    u32(2);
    u32(static_cast<uint32_t>(12 + 8 + js.size() + 8 + bin_.size()));
    u32(static_cast<uint32_t>(js.size()));
    out.append("JSON");
    out.append(js);
    u32(static_cast<uint32_t>(bin_.size()));
    out.append(std::string("BIN\0", 4));
    out.append(bin_);
    return out;
  }

 private:
  json doc_;
  std::string bin_;
};

struct Primitive {
  std::vector<float> positions, uvs, colors;  // y-up, relative to the tile centre
  std::vector<uint32_t> indices;
};

void AddPrimitive(Glb* glb, const Primitive& p, int material, bool draco, json* prims) {
  const size_t n = p.positions.size() / 3;
  const bool has_uv = !p.uvs.empty(), has_col = !p.colors.empty();
  std::vector<double> lo(3, 1e300), hi(3, -1e300);
  for (size_t i = 0; i < n; ++i)
    for (int k = 0; k < 3; ++k) {
      lo[k] = std::min<double>(lo[k], p.positions[3 * i + k]);
      hi[k] = std::max<double>(hi[k], p.positions[3 * i + k]);
    }
  json prim = {{"material", material}, {"mode", 4}, {"attributes", json::object()}};
  if (!draco) {
    prim["attributes"]["POSITION"] =
        glb->Accessor(glb->View(p.positions.data(), p.positions.size() * 4), 5126, n, "VEC3",
                      {{"min", lo}, {"max", hi}});
    if (has_uv)
      prim["attributes"]["TEXCOORD_0"] =
          glb->Accessor(glb->View(p.uvs.data(), p.uvs.size() * 4), 5126, n, "VEC2");
    if (has_col)
      prim["attributes"]["COLOR_0"] =
          glb->Accessor(glb->View(p.colors.data(), p.colors.size() * 4), 5126, n, "VEC3");
    prim["indices"] = glb->Accessor(glb->View(p.indices.data(), p.indices.size() * 4), 5125,
                                    p.indices.size(), "SCALAR");
    prims->push_back(prim);
    return;
  }
  const size_t faces = p.indices.size() / 3;
  draco::TriangleSoupMeshBuilder b;
  b.Start(static_cast<int>(faces));
  const int pa = b.AddAttribute(draco::GeometryAttribute::POSITION, 3, draco::DT_FLOAT32);
  const int ta =
      has_uv ? b.AddAttribute(draco::GeometryAttribute::TEX_COORD, 2, draco::DT_FLOAT32) : -1;
  const int ca =
      has_col ? b.AddAttribute(draco::GeometryAttribute::COLOR, 3, draco::DT_FLOAT32) : -1;
  for (size_t f = 0; f < faces; ++f) {
    const uint32_t i0 = p.indices[3 * f], i1 = p.indices[3 * f + 1], i2 = p.indices[3 * f + 2];
    const draco::FaceIndex fi(static_cast<uint32_t>(f));
    b.SetAttributeValuesForFace(pa, fi, &p.positions[3 * i0], &p.positions[3 * i1],
                                &p.positions[3 * i2]);
    if (ta >= 0)
      b.SetAttributeValuesForFace(ta, fi, &p.uvs[2 * i0], &p.uvs[2 * i1], &p.uvs[2 * i2]);
    if (ca >= 0)
      b.SetAttributeValuesForFace(ca, fi, &p.colors[3 * i0], &p.colors[3 * i1], &p.colors[3 * i2]);
  }
  std::unique_ptr<draco::Mesh> dm = b.Finalize();
  RIM_CHECK(dm != nullptr) << "Draco could not build a mesh of " << faces << " triangles";
  draco::Encoder enc;
  enc.SetAttributeQuantization(draco::GeometryAttribute::POSITION, 18);
  enc.SetAttributeQuantization(draco::GeometryAttribute::TEX_COORD, 18);
  enc.SetAttributeQuantization(draco::GeometryAttribute::COLOR, 10);
  enc.SetSpeedOptions(5, 5);
  draco::EncoderBuffer buf;
  const draco::Status st = enc.EncodeMeshToBuffer(*dm, &buf);
  RIM_CHECK(st.ok()) << "Draco encoding failed: " << st.error_msg_string();
  const int view = glb->View(buf.data(), buf.size());
  const size_t points = dm->num_points();
  json ext_attrs = json::object();
  auto uid = [&](draco::GeometryAttribute::Type t) {
    return static_cast<int>(dm->GetNamedAttribute(t)->unique_id());
  };
  prim["attributes"]["POSITION"] =
      glb->Accessor(-1, 5126, points, "VEC3", {{"min", lo}, {"max", hi}});
  ext_attrs["POSITION"] = uid(draco::GeometryAttribute::POSITION);
  if (has_uv) {
    prim["attributes"]["TEXCOORD_0"] = glb->Accessor(-1, 5126, points, "VEC2");
    ext_attrs["TEXCOORD_0"] = uid(draco::GeometryAttribute::TEX_COORD);
  }
  if (has_col) {
    prim["attributes"]["COLOR_0"] = glb->Accessor(-1, 5126, points, "VEC3");
    ext_attrs["COLOR_0"] = uid(draco::GeometryAttribute::COLOR);
  }
  prim["indices"] = glb->Accessor(-1, 5125, dm->num_faces() * 3, "SCALAR");
  prim["extensions"]["KHR_draco_mesh_compression"] = {{"bufferView", view},
                                                      {"attributes", ext_attrs}};
  prims->push_back(prim);
}

struct TileSpec {
  std::string name;
  std::vector<int> faces;
  bool coarse = false;
};

class Writer {
 public:
  Writer(const Mesh& mesh, const std::string& dir, const TilesetWriteOptions& o)
      : mesh_(mesh), dir_(dir), o_(o) {}

  TilesetWriteReport Run() {
    o_.Check();
    mesh_.Check("tileset source mesh");
    fs::create_directories(fs::path(dir_) / "tiles" / "textures");
    const Eigen::AlignedBox3f bounds = mesh_.Bounds();
    int ground = -1;
    for (size_t m = 0; m < mesh_.materials.size(); ++m)
      if (mesh_.materials[m].name == o_.ground_material) ground = static_cast<int>(m);
    // The levels.
    TileSpec root{"root", {}, true};
    std::vector<TileSpec> children(static_cast<size_t>(o_.grid) * o_.grid);
    const double x0 = bounds.min().x(), y0 = bounds.min().y();
    const double dx = (bounds.max().x() - x0) / o_.grid, dy = (bounds.max().y() - y0) / o_.grid;
    for (int r = 0; r < o_.grid; ++r)
      for (int c = 0; c < o_.grid; ++c)
        children[r * o_.grid + c].name = std::to_string(c) + "_" + std::to_string(r);
    double ground_min = 1e300, other_max = -1e300;
    for (size_t f = 0; f < mesh_.faces.size(); ++f) {
      const Eigen::Vector3i& tri = mesh_.faces[f];
      const Eigen::Vector3f centroid =
          (mesh_.vertices[tri[0]] + mesh_.vertices[tri[1]] + mesh_.vertices[tri[2]]) / 3.f;
      const int c = std::clamp(static_cast<int>((centroid.x() - x0) / dx), 0, o_.grid - 1);
      const int r = std::clamp(static_cast<int>((centroid.y() - y0) / dy), 0, o_.grid - 1);
      children[r * o_.grid + c].faces.push_back(static_cast<int>(f));
      const bool is_ground = ground < 0 || mesh_.face_material[f] == ground;
      for (int k = 0; k < 3; ++k) {
        const double z = mesh_.vertices[tri[k]].z();
        if (is_ground)
          ground_min = std::min(ground_min, z);
        else
          other_max = std::max(other_max, z);
      }
      if (is_ground) root.faces.push_back(static_cast<int>(f));
    }
    // What the coarse level leaves out, as a length: the tallest omitted geometry, else the
    // coarse texel.
    double texel = 0;
    for (const Texture& t : mesh_.textures)
      texel = std::max(
          texel, static_cast<double>(bounds.max().x() - bounds.min().x()) / std::max(1, t.width));
    const double root_error = other_max > -1e300 ? std::max(other_max - ground_min, 1e-3)
                                                 : std::max(texel * o_.coarse_factor, 1e-3);

    TilesetWriteReport report;
    report.root_geometric_error = root_error;
    json root_json = TileJson(root, root_error, &report);
    root_json["refine"] = "REPLACE";
    // The root's volume is centred on the area origin, so a tileset's default origin is the mesh's.
    const Eigen::Vector3d half(
        std::max(-bounds.min().x(), bounds.max().x()),
        std::max(-bounds.min().y(), bounds.max().y()),
        std::max(std::abs(bounds.min().z()), std::abs(bounds.max().z())) + 1.0);
    root_json["boundingVolume"] = {
        {"box", {0, 0, 0, half.x(), 0, 0, 0, half.y(), 0, 0, 0, half.z()}}};
    const Eigen::Matrix4d ecef_from_enu = mesh_.area.ecef_from_enu().Matrix4();
    std::vector<double> transform;
    for (int c = 0; c < 4; ++c)
      for (int r = 0; r < 4; ++r) transform.push_back(ecef_from_enu(r, c));  // column-major
    root_json["transform"] = transform;
    root_json["children"] = json::array();
    for (const TileSpec& t : children)
      if (!t.faces.empty()) root_json["children"].push_back(TileJson(t, 0.0, &report));
    json ts = {{"asset",
                {{"version", o_.format == "glb" ? "1.1" : "1.0"},
                 {"generator", "rim scene --tileset-out"}}},
               {"geometricError", 2 * root_error},
               {"root", root_json}};
    const std::string text = ts.dump(1) + "\n";
    WriteFileAtomic((fs::path(dir_) / "tileset.json").string(), text);
    report.bytes += text.size();
    return report;
  }

 private:
  // Writes the tile's content and returns its tileset.json entry.
  json TileJson(const TileSpec& t, double error, TilesetWriteReport* report) {
    Eigen::AlignedBox3d box;
    for (int f : t.faces)
      for (int k = 0; k < 3; ++k) box.extend(mesh_.vertices[mesh_.faces[f][k]].cast<double>());
    const Eigen::Vector3d centre = box.center(),
                          half = (box.max() - box.min()) / 2 + Eigen::Vector3d::Constant(0.01);
    const std::string file = "tiles/" + t.name + "." + o_.format;
    const std::string bytes = Content(t, centre);
    WriteFileAtomic((fs::path(dir_) / file).string(), bytes);
    report->bytes += bytes.size();
    ++report->tiles;
    return {
        {"boundingVolume",
         {{"box",
           {centre.x(), centre.y(), centre.z(), half.x(), 0, 0, 0, half.y(), 0, 0, 0, half.z()}}}},
        {"geometricError", error},
        {"content", {{"uri", file}}}};
  }

  // The glTF texture for `texture` as the tile uses it over uv box [lo, hi] (our convention);
  // sets *uv_map to the affine map of uvs into it.
  int TextureFor(Glb* glb, int texture, bool coarse, const Eigen::Vector2f& lo,
                 const Eigen::Vector2f& hi, Eigen::Vector4f* uv_map) {
    *uv_map = Eigen::Vector4f(1, 0, 1, 0);  // u' = a u + b, v' = c v + d
    const Texture& t = mesh_.textures[texture];
    if (coarse) {
      return glb->Texture(
          {{"mimeType", "image/jpeg"},
           {"bufferView", glb_view(glb, Jpeg(Downsample(t, o_.coarse_factor), o_.jpeg_quality))}});
    }
    const bool inside = lo.minCoeff() >= -1e-4f && hi.maxCoeff() <= 1 + 1e-4f;
    if (inside) {
      const int c0 = std::clamp(static_cast<int>(std::floor(lo.x() * t.width)) - 2, 0, t.width - 1);
      const int c1 = std::clamp(static_cast<int>(std::ceil(hi.x() * t.width)) + 2, c0 + 1, t.width);
      const int r0 =
          std::clamp(static_cast<int>(std::floor((1 - hi.y()) * t.height)) - 2, 0, t.height - 1);
      const int r1 =
          std::clamp(static_cast<int>(std::ceil((1 - lo.y()) * t.height)) + 2, r0 + 1, t.height);
      const int w = c1 - c0, h = r1 - r0;
      if (static_cast<double>(w) * h < 0.5 * t.width * t.height) {
        // x' = x - c0 in pixels: u' = (u W - c0) / w; rows from the top: (1 - v') h = (1 - v) H -
        // r0.
        *uv_map = Eigen::Vector4f(static_cast<float>(t.width) / w, -static_cast<float>(c0) / w,
                                  static_cast<float>(t.height) / h,
                                  1.f - static_cast<float>(t.height - r0) / h);
        return glb->Texture(
            {{"mimeType", "image/jpeg"},
             {"bufferView", glb_view(glb, Jpeg(Crop(t, c0, r0, w, h), o_.jpeg_quality))}});
      }
    }
    const std::string name = "textures/t" + std::to_string(texture) + ".jpg";
    if (!shared_written_.count(texture)) {
      WriteFileAtomic((fs::path(dir_) / "tiles" / name).string(), Jpeg(t, o_.jpeg_quality));
      shared_written_.insert(texture);
    }
    return glb->Texture({{"uri", name}});
  }
  static int glb_view(Glb* glb, const std::string& bytes) {
    return glb->View(bytes.data(), bytes.size());
  }

  std::string Content(const TileSpec& t, const Eigen::Vector3d& centre) {
    Glb glb;
    std::map<int, std::vector<int>> by_material;
    for (int f : t.faces) by_material[mesh_.face_material[f]].push_back(f);
    json prims = json::array();
    for (const auto& [mi, faces] : by_material) {
      const Material& m = mesh_.materials[mi];
      const bool textured = m.texture >= 0 && !mesh_.uvs.empty();
      Eigen::Vector2f lo(1e30f, 1e30f), hi(-1e30f, -1e30f);
      if (textured)
        for (int f : faces)
          for (int k = 0; k < 3; ++k) {
            lo = lo.cwiseMin(mesh_.uvs[mesh_.faces[f][k]]);
            hi = hi.cwiseMax(mesh_.uvs[mesh_.faces[f][k]]);
          }
      Eigen::Vector4f uv_map(1, 0, 1, 0);
      const int tex = textured ? TextureFor(&glb, m.texture, t.coarse, lo, hi, &uv_map) : -1;
      const int material = glb.Material(m.name, m.color, tex);
      Primitive p;
      std::map<int, uint32_t> local;
      const bool colors = m.vertex_colors && !mesh_.colors.empty();
      for (int f : faces)
        for (int k = 0; k < 3; ++k) {
          const int v = mesh_.faces[f][k];
          auto [it, fresh] = local.emplace(v, static_cast<uint32_t>(local.size()));
          if (fresh) {
            const Eigen::Vector3d q = ToYUp(mesh_.vertices[v].cast<double>() - centre);
            p.positions.insert(
                p.positions.end(),
                {static_cast<float>(q.x()), static_cast<float>(q.y()), static_cast<float>(q.z())});
            if (tex >= 0) {
              const Eigen::Vector2f& uv = mesh_.uvs[v];
              const float u = uv_map[0] * uv.x() + uv_map[1], vv = uv_map[2] * uv.y() + uv_map[3];
              p.uvs.insert(p.uvs.end(), {u, 1.f - vv});  // glTF v runs down
            }
            if (colors) {
              const Eigen::Vector3f& c = mesh_.colors[v];
              p.colors.insert(p.colors.end(), {c.x(), c.y(), c.z()});
            }
          }
          p.indices.push_back(it->second);
        }
      AddPrimitive(&glb, p, material, o_.draco, &prims);
    }
    glb.doc()["meshes"].push_back({{"primitives", prims}});
    json node = {{"mesh", 0}};
    if (o_.format == "glb") {
      const Eigen::Vector3d t_yup = ToYUp(centre);
      node["translation"] = {t_yup.x(), t_yup.y(), t_yup.z()};
    }
    glb.doc()["nodes"].push_back(node);
    glb.doc()["scenes"] = json::array({{{"nodes", {0}}}});
    if (o_.draco) {
      glb.doc()["extensionsUsed"] = {"KHR_draco_mesh_compression"};
      glb.doc()["extensionsRequired"] = {"KHR_draco_mesh_compression"};
    }
    const std::string body = glb.Finish();
    if (o_.format == "glb") return body;
    // b3dm: header, feature table {"BATCH_LENGTH": 0, "RTC_CENTER": [...]} padded to 8 bytes.
    std::string ft =
        json({{"BATCH_LENGTH", 0}, {"RTC_CENTER", {centre.x(), centre.y(), centre.z()}}}).dump();
    while ((28 + ft.size()) % 8) ft.push_back(' ');
    std::string out;
    auto u32 = [&out](uint32_t v) { out.append(reinterpret_cast<const char*>(&v), 4); };
    out.append("b3dm");
    u32(1);
    u32(static_cast<uint32_t>(28 + ft.size() + body.size()));
    u32(static_cast<uint32_t>(ft.size()));
    u32(0);
    u32(0);
    u32(0);
    out.append(ft);
    out.append(body);
    return out;
  }

  const Mesh& mesh_;
  std::string dir_;
  TilesetWriteOptions o_;
  std::set<int> shared_written_;
};

}  // namespace

TilesetWriteReport WriteTileset(const Mesh& mesh, const std::string& dir,
                                const TilesetWriteOptions& options) {
  return Writer(mesh, dir, options).Run();
}

}  // namespace rim
