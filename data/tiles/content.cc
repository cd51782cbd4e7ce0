// Tile contents: b3dm / cmpt containers (ours), glTF through tinygltf (Debian's libtinygltf-dev),
// Draco through libdraco, images through OpenCV. Every offset read from a file is checked
// against its size before it is used.
#define TINYGLTF_IMPLEMENTATION
#define TINYGLTF_NO_STB_IMAGE
#define TINYGLTF_NO_STB_IMAGE_WRITE
#define TINYGLTF_NO_INCLUDE_JSON
#include <nlohmann/json.hpp>
#include <tiny_gltf.h>

#include <draco/compression/decode.h>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <spdlog/spdlog.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <map>

#include "data/core/check.h"
#include "data/core/fs.h"
#include "data/tiles/tileset.h"

namespace rim {
namespace fs = std::filesystem;

namespace {

uint32_t U32(const std::string& b, size_t at) {
  uint32_t v = 0;
  std::memcpy(&v, b.data() + at, 4);  // little-endian files on little-endian hosts
  return v;
}

// Keeps the encoded bytes; decoding happens in TextureOf (OpenCV, cached by source).
bool KeepImageBytes(tinygltf::Image* image, const int, std::string*, std::string*, int, int,
                    const unsigned char* bytes, int size, void*) {
  image->image.assign(bytes, bytes + size);
  image->width = image->height = -1;
  image->component = 0;
  return true;
}

// glTF y-up -> 3D Tiles z-up: (x, y, z) -> (x, -z, y).
Eigen::Matrix4d YUpToZUp() {
  Eigen::Matrix4d m = Eigen::Matrix4d::Identity();
  m.topLeftCorner<3, 3>() << 1, 0, 0, 0, 0, -1, 0, 1, 0;
  return m;
}

Eigen::Matrix4d NodeMatrix(const tinygltf::Node& n) {
  Eigen::Matrix4d m = Eigen::Matrix4d::Identity();
  if (n.matrix.size() == 16) {
    for (int i = 0; i < 16; ++i) m(i % 4, i / 4) = n.matrix[i];
    return m;
  }
  Eigen::Affine3d a = Eigen::Affine3d::Identity();
  if (n.translation.size() == 3)
    a.translate(Eigen::Vector3d(n.translation[0], n.translation[1], n.translation[2]));
  if (n.rotation.size() == 4)
    a.rotate(Eigen::Quaterniond(n.rotation[3], n.rotation[0], n.rotation[1], n.rotation[2])
                 .normalized());
  if (n.scale.size() == 3) a.scale(Eigen::Vector3d(n.scale[0], n.scale[1], n.scale[2]));
  return a.matrix();
}

// One vertex attribute as floats (count x components), from an accessor: float, or integer types
// (normalized or not: KHR_mesh_quantization), strided or packed.
std::vector<float> ReadAccessor(const tinygltf::Model& model, int index, int components,
                                const std::string& what, const std::string& file) {
  RIM_CHECK(index >= 0 && index < static_cast<int>(model.accessors.size()))
      << "tile '" << file << "': " << what << " accessor " << index << " does not exist";
  const tinygltf::Accessor& acc = model.accessors[index];
  const int n_comp = tinygltf::GetNumComponentsInType(static_cast<uint32_t>(acc.type));
  RIM_CHECK(n_comp >= 1 &&
            (components == 0 || n_comp == components || (components == 3 && n_comp == 4)))
      << "tile '" << file << "': " << what << " has " << n_comp << " components";
  const int comp_size = tinygltf::GetComponentSizeInBytes(static_cast<uint32_t>(acc.componentType));
  RIM_CHECK(comp_size > 0) << "tile '" << file << "': " << what << " has an unknown component type "
                           << acc.componentType;
  std::vector<float> out(acc.count * static_cast<size_t>(n_comp), 0.f);
  if (acc.bufferView < 0) return out;  // all zeros (glTF: sparse or absent data)
  RIM_CHECK(acc.bufferView < static_cast<int>(model.bufferViews.size()))
      << "tile '" << file << "': " << what << " names bufferView " << acc.bufferView
      << " which does not exist";
  const tinygltf::BufferView& view = model.bufferViews[acc.bufferView];
  RIM_CHECK(view.buffer >= 0 && view.buffer < static_cast<int>(model.buffers.size()))
      << "tile '" << file << "': bufferView " << acc.bufferView << " names a missing buffer";
  const auto& data = model.buffers[view.buffer].data;
  const size_t elem = static_cast<size_t>(comp_size) * n_comp;
  const size_t stride = view.byteStride > 0 ? view.byteStride : elem;
  const size_t begin = view.byteOffset + acc.byteOffset;
  RIM_CHECK(acc.count == 0 || (begin + (acc.count - 1) * stride + elem <= data.size() &&
                               acc.byteOffset + (acc.count - 1) * stride + elem <= view.byteLength))
      << "tile '" << file << "': " << what << " (" << acc.count
      << " elements) runs past its buffer (truncated or corrupt glTF)";
  for (size_t i = 0; i < acc.count; ++i) {
    const unsigned char* p = data.data() + begin + i * stride;
    for (int c = 0; c < n_comp; ++c) {
      const unsigned char* q = p + static_cast<size_t>(c) * comp_size;
      double v = 0;
      switch (acc.componentType) {
        case TINYGLTF_COMPONENT_TYPE_FLOAT: {
          float f;
          std::memcpy(&f, q, 4);
          v = f;
          break;
        }
        case TINYGLTF_COMPONENT_TYPE_DOUBLE: {
          double d;
          std::memcpy(&d, q, 8);
          v = d;
          break;
        }
        case TINYGLTF_COMPONENT_TYPE_BYTE: {
          int8_t x;
          std::memcpy(&x, q, 1);
          v = acc.normalized ? std::max(x / 127.0, -1.0) : x;
          break;
        }
        case TINYGLTF_COMPONENT_TYPE_UNSIGNED_BYTE: {
          uint8_t x = *q;
          v = acc.normalized ? x / 255.0 : x;
          break;
        }
        case TINYGLTF_COMPONENT_TYPE_SHORT: {
          int16_t x;
          std::memcpy(&x, q, 2);
          v = acc.normalized ? std::max(x / 32767.0, -1.0) : x;
          break;
        }
        case TINYGLTF_COMPONENT_TYPE_UNSIGNED_SHORT: {
          uint16_t x;
          std::memcpy(&x, q, 2);
          v = acc.normalized ? x / 65535.0 : x;
          break;
        }
        case TINYGLTF_COMPONENT_TYPE_UNSIGNED_INT: {
          uint32_t x;
          std::memcpy(&x, q, 4);
          v = x;
          break;
        }
        case TINYGLTF_COMPONENT_TYPE_INT: {
          int32_t x;
          std::memcpy(&x, q, 4);
          v = x;
          break;
        }
        default:
          RIM_FAIL() << "tile '" << file << "': " << what << " component type "
                     << acc.componentType;
      }
      out[i * n_comp + c] = static_cast<float>(v);
    }
  }
  return out;
}

// Index accessors as exact integers (u8 / u16 / u32).
std::vector<uint32_t> ReadIndices(const tinygltf::Model& model, int index,
                                  const std::string& file) {
  RIM_CHECK(index >= 0 && index < static_cast<int>(model.accessors.size()))
      << "tile '" << file << "': index accessor " << index << " does not exist";
  const tinygltf::Accessor& acc = model.accessors[index];
  const int size = tinygltf::GetComponentSizeInBytes(static_cast<uint32_t>(acc.componentType));
  RIM_CHECK(acc.type == TINYGLTF_TYPE_SCALAR &&
            (acc.componentType == TINYGLTF_COMPONENT_TYPE_UNSIGNED_BYTE ||
             acc.componentType == TINYGLTF_COMPONENT_TYPE_UNSIGNED_SHORT ||
             acc.componentType == TINYGLTF_COMPONENT_TYPE_UNSIGNED_INT))
      << "tile '" << file << "': indices must be unsigned scalars";
  std::vector<uint32_t> out(acc.count, 0);
  if (acc.bufferView < 0) return out;
  RIM_CHECK(acc.bufferView < static_cast<int>(model.bufferViews.size()))
      << "tile '" << file << "': indices name a missing bufferView";
  const tinygltf::BufferView& view = model.bufferViews[acc.bufferView];
  RIM_CHECK(view.buffer >= 0 && view.buffer < static_cast<int>(model.buffers.size()))
      << "tile '" << file << "': indices name a missing buffer";
  const auto& data = model.buffers[view.buffer].data;
  const size_t stride = view.byteStride > 0 ? view.byteStride : static_cast<size_t>(size);
  const size_t begin = view.byteOffset + acc.byteOffset;
  RIM_CHECK(acc.count == 0 || begin + (acc.count - 1) * stride + size <= data.size())
      << "tile '" << file << "': indices run past their buffer (truncated or corrupt glTF)";
  for (size_t i = 0; i < acc.count; ++i) {
    const unsigned char* p = data.data() + begin + i * stride;
    uint32_t v = 0;
    if (size == 1)
      v = *p;
    else if (size == 2) {
      uint16_t x;
      std::memcpy(&x, p, 2);
      v = x;
    } else
      std::memcpy(&v, p, 4);
    out[i] = v;
  }
  return out;
}

int Components(const tinygltf::Model& model, int accessor) {
  return tinygltf::GetNumComponentsInType(static_cast<uint32_t>(model.accessors.at(accessor).type));
}

// A primitive's triangles: positions (3 per vertex), optional uv (2) and colour (3 or 4),
// indices (3 per triangle).
struct Geometry {
  std::vector<float> positions, uvs, colors;
  int color_components = 0;
  std::vector<uint32_t> indices;
};

Geometry DecodeDraco(const tinygltf::Model& model, const tinygltf::Primitive& prim,
                     const tinygltf::Value& ext, const std::string& file) {
  const tinygltf::Value& bv = ext.Get("bufferView");
  const tinygltf::Value& attrs = ext.Get("attributes");
  RIM_CHECK(bv.IsInt() && attrs.IsObject())
      << "tile '" << file << "': KHR_draco_mesh_compression needs bufferView and attributes";
  const int view_index = bv.Get<int>();
  RIM_CHECK(view_index >= 0 && view_index < static_cast<int>(model.bufferViews.size()))
      << "tile '" << file << "': the Draco bufferView " << view_index << " does not exist";
  const tinygltf::BufferView& view = model.bufferViews[view_index];
  RIM_CHECK(view.buffer >= 0 && view.buffer < static_cast<int>(model.buffers.size()) &&
            view.byteOffset + view.byteLength <= model.buffers[view.buffer].data.size())
      << "tile '" << file << "': the Draco buffer runs past the file (truncated)";
  draco::DecoderBuffer buffer;
  buffer.Init(
      reinterpret_cast<const char*>(model.buffers[view.buffer].data.data() + view.byteOffset),
      view.byteLength);
  draco::Decoder decoder;
  auto result = decoder.DecodeMeshFromBuffer(&buffer);
  RIM_CHECK(result.ok() && result.value())
      << "tile '" << file << "': the Draco mesh does not decode ("
      << result.status().error_msg_string() << ")";
  const draco::Mesh& dm = *result.value();
  Geometry g;
  auto read = [&](const std::string& name, std::vector<float>* out, int* comps) {
    if (!attrs.Has(name)) return;
    RIM_CHECK(attrs.Get(name).IsInt())
        << "tile '" << file << "': Draco attribute " << name << " id";
    const draco::PointAttribute* a = dm.GetAttributeByUniqueId(attrs.Get(name).Get<int>());
    RIM_CHECK(a != nullptr) << "tile '" << file << "': the Draco mesh has no attribute id "
                            << attrs.Get(name).Get<int>() << " for " << name;
    const int n = a->num_components();
    RIM_CHECK(n >= 1 && n <= 4) << "tile '" << file << "': Draco " << name << " has " << n
                                << " components";
    *comps = n;
    // Normalized integer attributes (colours as bytes) come back in [0, 1] as glTF reads them.
    auto acc_it = prim.attributes.find(name);
    const bool normalized = acc_it != prim.attributes.end() && acc_it->second >= 0 &&
                            acc_it->second < static_cast<int>(model.accessors.size()) &&
                            model.accessors[acc_it->second].normalized;
    out->resize(dm.num_points() * static_cast<size_t>(n));
    for (draco::PointIndex i(0); i < dm.num_points(); ++i) {
      float v[4] = {0, 0, 0, 0};
      RIM_CHECK(a->ConvertValue<float>(a->mapped_index(i), static_cast<int8_t>(n), v))
          << "tile '" << file << "': Draco " << name << " value " << i.value()
          << " does not convert";
      double scale = 1;
      if (normalized || a->normalized()) {
        if (a->data_type() == draco::DT_UINT8)
          scale = 1.0 / 255;
        else if (a->data_type() == draco::DT_UINT16)
          scale = 1.0 / 65535;
      }
      for (int c = 0; c < n; ++c) (*out)[i.value() * n + c] = static_cast<float>(v[c] * scale);
    }
  };
  int pc = 0, uc = 0;
  read("POSITION", &g.positions, &pc);
  RIM_CHECK(pc == 3) << "tile '" << file << "': the Draco mesh has no 3-component POSITION";
  read("TEXCOORD_0", &g.uvs, &uc);
  if (uc != 2) g.uvs.clear();
  read("COLOR_0", &g.colors, &g.color_components);
  if (g.color_components < 3) g.colors.clear(), g.color_components = 0;
  g.indices.reserve(dm.num_faces() * 3);
  for (draco::FaceIndex f(0); f < dm.num_faces(); ++f)
    for (int k = 0; k < 3; ++k) g.indices.push_back(dm.face(f)[k].value());
  return g;
}

Geometry ReadPrimitive(const tinygltf::Model& model, const tinygltf::Primitive& prim,
                       const std::string& file) {
  auto draco_it = prim.extensions.find("KHR_draco_mesh_compression");
  if (draco_it != prim.extensions.end()) return DecodeDraco(model, prim, draco_it->second, file);
  Geometry g;
  auto pos = prim.attributes.find("POSITION");
  RIM_CHECK(pos != prim.attributes.end()) << "tile '" << file << "': a primitive has no POSITION";
  g.positions = ReadAccessor(model, pos->second, 3, "POSITION", file);
  const size_t n = g.positions.size() / 3;
  auto uv = prim.attributes.find("TEXCOORD_0");
  if (uv != prim.attributes.end()) g.uvs = ReadAccessor(model, uv->second, 2, "TEXCOORD_0", file);
  auto col = prim.attributes.find("COLOR_0");
  if (col != prim.attributes.end()) {
    g.colors = ReadAccessor(model, col->second, 0, "COLOR_0", file);
    g.color_components = Components(model, col->second);
    if (g.color_components < 3) g.colors.clear(), g.color_components = 0;
  }
  RIM_CHECK(g.uvs.empty() || g.uvs.size() == 2 * n)
      << "tile '" << file << "': TEXCOORD_0 and POSITION differ in count";
  RIM_CHECK(g.colors.empty() || g.colors.size() == static_cast<size_t>(g.color_components) * n)
      << "tile '" << file << "': COLOR_0 and POSITION differ in count";
  std::vector<uint32_t> idx;
  if (prim.indices >= 0) {
    idx = ReadIndices(model, prim.indices, file);
  } else {
    for (size_t i = 0; i < n; ++i) idx.push_back(static_cast<uint32_t>(i));
  }
  // Triangle strips and fans become lists.
  if (prim.mode == TINYGLTF_MODE_TRIANGLE_STRIP) {
    for (size_t i = 2; i < idx.size(); ++i) {
      if (i % 2 == 0)
        g.indices.insert(g.indices.end(), {idx[i - 2], idx[i - 1], idx[i]});
      else
        g.indices.insert(g.indices.end(), {idx[i - 1], idx[i - 2], idx[i]});
    }
  } else if (prim.mode == TINYGLTF_MODE_TRIANGLE_FAN) {
    for (size_t i = 2; i < idx.size(); ++i)
      g.indices.insert(g.indices.end(), {idx[0], idx[i - 1], idx[i]});
  } else {
    idx.resize(idx.size() / 3 * 3);
    g.indices = std::move(idx);
  }
  return g;
}

// Reads one glTF model's triangles into the mesh. `ecef_from_gltf` maps the glTF scene's (y-up
// already rotated) root frame to ECEF.
class GltfReader {
 public:
  GltfReader(const tinygltf::Model& model, const std::string& file, Mesh* mesh,
             TilesetLoadStats* stats)
      : model_(model), file_(file), mesh_(mesh), stats_(stats) {}

  void Read(const Eigen::Matrix4d& ecef_from_root) {
    enu_from_ecef_ = mesh_->area.enu_from_ecef().Matrix4();
    std::vector<int> roots;
    const int scene = model_.defaultScene >= 0 ? model_.defaultScene : 0;
    if (scene < static_cast<int>(model_.scenes.size())) {
      roots = model_.scenes[scene].nodes;
    } else {
      for (size_t i = 0; i < model_.nodes.size(); ++i) roots.push_back(static_cast<int>(i));
      for (const auto& n : model_.nodes)
        for (int c : n.children)
          roots.erase(std::remove(roots.begin(), roots.end(), c), roots.end());
    }
    for (int r : roots) Node(r, ecef_from_root, 0);
  }

 private:
  void Node(int index, const Eigen::Matrix4d& parent, int depth) {
    RIM_CHECK(index >= 0 && index < static_cast<int>(model_.nodes.size()))
        << "tile '" << file_ << "': node " << index << " does not exist";
    RIM_CHECK(depth < 64) << "tile '" << file_ << "': the node tree is deeper than 64 (a cycle?)";
    const tinygltf::Node& n = model_.nodes[index];
    const Eigen::Matrix4d m = parent * NodeMatrix(n);
    RIM_CHECK(m.allFinite()) << "tile '" << file_ << "': node " << index
                             << " has a non-finite transform";
    if (n.mesh >= 0) {
      RIM_CHECK(n.mesh < static_cast<int>(model_.meshes.size()))
          << "tile '" << file_ << "': node " << index << " names missing mesh " << n.mesh;
      for (const auto& prim : model_.meshes[n.mesh].primitives) Primitive(prim, m);
    }
    for (int c : n.children) Node(c, m, depth + 1);
  }

  void Primitive(const tinygltf::Primitive& prim, const Eigen::Matrix4d& ecef_from_node) {
    if (prim.mode != TINYGLTF_MODE_TRIANGLES && prim.mode != TINYGLTF_MODE_TRIANGLE_STRIP &&
        prim.mode != TINYGLTF_MODE_TRIANGLE_FAN && prim.mode != -1) {
      ++stats_->skipped["glTF point/line primitive"];
      return;
    }
    Geometry g = ReadPrimitive(model_, prim, file_);
    const size_t n = g.positions.size() / 3;
    for (uint32_t i : g.indices)
      RIM_CHECK(i < n) << "tile '" << file_ << "': index " << i << " is past the " << n
                       << " vertices (corrupt glTF)";
    Material mat;
    Eigen::Matrix3d uv_transform = Eigen::Matrix3d::Identity();
    if (prim.material >= 0 && prim.material < static_cast<int>(model_.materials.size())) {
      const tinygltf::Material& gm = model_.materials[prim.material];
      mat.name = gm.name;
      const auto& f = gm.pbrMetallicRoughness.baseColorFactor;
      if (f.size() >= 3) mat.color = Eigen::Vector3f(f[0], f[1], f[2]);
      const auto& ti = gm.pbrMetallicRoughness.baseColorTexture;
      if (ti.index >= 0 && !g.uvs.empty()) {
        mat.texture = TextureOf(ti.index);
        auto tt = ti.extensions.find("KHR_texture_transform");
        if (tt != ti.extensions.end()) uv_transform = TextureTransform(tt->second);
      }
      if (ti.texCoord > 0) ++stats_->skipped["texture on TEXCOORD_1+ (TEXCOORD_0 used)"];
    }
    if (!g.colors.empty()) {
      mat.vertex_colors = true;
      if (mat.texture < 0) mat.color = Eigen::Vector3f::Ones();
    }
    const int mat_index = mesh_->AddMaterial(mat);
    const Eigen::Matrix4d enu_from_node = enu_from_ecef_ * ecef_from_node;
    const int v0 = static_cast<int>(mesh_->vertices.size());
    if (!mesh_->uvs.empty() || mat.texture >= 0) mesh_->uvs.resize(v0, Eigen::Vector2f::Zero());
    if (!mesh_->colors.empty() || mat.vertex_colors)
      mesh_->colors.resize(v0, Eigen::Vector3f::Ones());
    for (size_t i = 0; i < n; ++i) {
      const Eigen::Vector3d p(g.positions[3 * i], g.positions[3 * i + 1], g.positions[3 * i + 2]);
      RIM_CHECK(p.allFinite()) << "tile '" << file_ << "': vertex " << i << " is not finite";
      mesh_->vertices.push_back((enu_from_node * p.homogeneous()).head<3>().cast<float>());
      if (mat.texture >= 0) {
        const Eigen::Vector3d uv =
            uv_transform * Eigen::Vector3d(g.uvs[2 * i], g.uvs[2 * i + 1], 1);
        mesh_->uvs.emplace_back(static_cast<float>(uv.x()),
                                static_cast<float>(1.0 - uv.y()));  // glTF v is down
      } else if (!mesh_->uvs.empty()) {
        mesh_->uvs.emplace_back(0.f, 0.f);
      }
      if (mat.vertex_colors) {
        const int c = g.color_components;
        mesh_->colors.emplace_back(g.colors[c * i], g.colors[c * i + 1], g.colors[c * i + 2]);
      } else if (!mesh_->colors.empty()) {
        mesh_->colors.emplace_back(1.f, 1.f, 1.f);
      }
    }
    for (size_t t = 0; t + 2 < g.indices.size(); t += 3) {
      mesh_->faces.emplace_back(v0 + static_cast<int>(g.indices[t]),
                                v0 + static_cast<int>(g.indices[t + 1]),
                                v0 + static_cast<int>(g.indices[t + 2]));
      mesh_->face_material.push_back(mat_index);
    }
    // Arrays added by a later primitive are padded for the vertices before it.
    if (!mesh_->uvs.empty()) mesh_->uvs.resize(mesh_->vertices.size(), Eigen::Vector2f::Zero());
    if (!mesh_->colors.empty())
      mesh_->colors.resize(mesh_->vertices.size(), Eigen::Vector3f::Ones());
  }

  // KHR_texture_transform: uv' = T(offset) * R(rotation) * S(scale) * uv (in glTF's uv space).
  static Eigen::Matrix3d TextureTransform(const tinygltf::Value& v) {
    double ox = 0, oy = 0, rot = 0, sx = 1, sy = 1;
    auto num = [](const tinygltf::Value& x) { return x.IsInt() ? x.Get<int>() : x.Get<double>(); };
    if (v.Has("offset") && v.Get("offset").IsArray() && v.Get("offset").ArrayLen() == 2)
      ox = num(v.Get("offset").Get(0)), oy = num(v.Get("offset").Get(1));
    if (v.Has("rotation") && v.Get("rotation").IsNumber()) rot = num(v.Get("rotation"));
    if (v.Has("scale") && v.Get("scale").IsArray() && v.Get("scale").ArrayLen() == 2)
      sx = num(v.Get("scale").Get(0)), sy = num(v.Get("scale").Get(1));
    Eigen::Matrix3d t, r, s;
    t << 1, 0, ox, 0, 1, oy, 0, 0, 1;
    r << std::cos(rot), std::sin(rot), 0, -std::sin(rot), std::cos(rot), 0, 0, 0, 1;
    s << sx, 0, 0, 0, sy, 0, 0, 0, 1;
    return t * r * s;
  }

  int TextureOf(int texture_index) {
    auto it = texture_cache_.find(texture_index);
    if (it != texture_cache_.end()) return it->second;
    int result = -1;
    if (texture_index < static_cast<int>(model_.textures.size())) {
      const tinygltf::Texture& tex = model_.textures[texture_index];
      if (tex.source >= 0 && tex.source < static_cast<int>(model_.images.size())) {
        const tinygltf::Image& img = model_.images[tex.source];
        // An image file that several tiles share is decoded once per load.
        std::string key;
        if (!img.uri.empty() && img.uri.rfind("data:", 0) != 0)
          key = (fs::path(file_).parent_path() / img.uri).lexically_normal().string();
        if (!key.empty()) {
          auto shared = stats_->textures_by_file.find(key);
          if (shared != stats_->textures_by_file.end()) {
            texture_cache_[texture_index] = shared->second;
            return shared->second;
          }
        }
        const std::vector<unsigned char>& bytes = img.image;
        cv::Mat bgr;
        if (!bytes.empty())
          bgr = cv::imdecode(cv::Mat(1, static_cast<int>(bytes.size()), CV_8UC1,
                                     const_cast<unsigned char*>(bytes.data())),
                             cv::IMREAD_COLOR);
        if (!bgr.empty()) {
          cv::Mat rgb;
          cv::cvtColor(bgr, rgb, cv::COLOR_BGR2RGB);
          Texture t;
          t.width = rgb.cols;
          t.height = rgb.rows;
          t.rgb.assign(rgb.data, rgb.data + rgb.total() * 3);
          mesh_->textures.push_back(std::move(t));
          result = static_cast<int>(mesh_->textures.size()) - 1;
          if (!key.empty()) stats_->textures_by_file[key] = result;
        } else {
          ++stats_->skipped["texture " + (img.mimeType.empty() ? std::string("that does not decode")
                                                               : img.mimeType)];
        }
      } else {
        // KTX2 / Basis sources sit in extensions (KHR_texture_basisu), not in `source`.
        ++stats_->skipped[tex.extensions.count("KHR_texture_basisu") ? "texture image/ktx2"
                                                                     : "texture without a source"];
      }
    }
    texture_cache_[texture_index] = result;
    return result;
  }

  const tinygltf::Model& model_;
  std::string file_;
  Mesh* mesh_;
  TilesetLoadStats* stats_;
  Eigen::Matrix4d enu_from_ecef_;
  std::map<int, int> texture_cache_;
};

// tinygltf (built without its own Draco decoding, which trusts the attribute ids it is given)
// refuses index accessors without a bufferView, which is how Draco primitives declare them. The
// indices come from the Draco mesh anyway: drop them from such primitives before parsing.
bool StripDracoIndices(nlohmann::json* doc) {
  bool changed = false;
  if (!doc->is_object() || !doc->contains("meshes") || !(*doc)["meshes"].is_array()) return false;
  for (auto& mesh : (*doc)["meshes"]) {
    if (!mesh.is_object() || !mesh.contains("primitives") || !mesh["primitives"].is_array())
      continue;
    for (auto& prim : mesh["primitives"]) {
      if (prim.is_object() && prim.contains("extensions") && prim["extensions"].is_object() &&
          prim["extensions"].contains("KHR_draco_mesh_compression") && prim.contains("indices")) {
        prim.erase("indices");
        changed = true;
      }
    }
  }
  return changed;
}

// The glTF bytes to give tinygltf: the same, or with the JSON (chunk) rewritten.
std::string PrepareGltf(const std::string& bytes, size_t begin, size_t end, bool binary) {
  try {
    if (!binary) {
      nlohmann::json doc = nlohmann::json::parse(bytes.begin() + begin, bytes.begin() + end);
      return StripDracoIndices(&doc) ? doc.dump() : bytes.substr(begin, end - begin);
    }
    if (end - begin < 20) return bytes.substr(begin, end - begin);
    const uint64_t json_len = U32(bytes, begin + 12);
    if (bytes.compare(begin + 16, 4, "JSON") != 0 || begin + 20 + json_len > end)
      return bytes.substr(begin, end - begin);
    nlohmann::json doc =
        nlohmann::json::parse(bytes.begin() + begin + 20, bytes.begin() + begin + 20 + json_len);
    if (!StripDracoIndices(&doc)) return bytes.substr(begin, end - begin);
    std::string js = doc.dump();
    while (js.size() % 4) js.push_back(' ');
    const std::string rest = bytes.substr(begin + 20 + json_len, end - (begin + 20 + json_len));
    std::string out;
    auto u32 = [&out](uint32_t v) { out.append(reinterpret_cast<const char*>(&v), 4); };
    out.append("glTF");
    u32(2);
    u32(static_cast<uint32_t>(20 + js.size() + rest.size()));
    u32(static_cast<uint32_t>(js.size()));
    out.append("JSON");
    out.append(js);
    out.append(rest);
    return out;
  } catch (const nlohmann::json::exception&) {
    return bytes.substr(begin, end - begin);  // tinygltf reports what is wrong
  }
}

void ReadGltf(const std::string& bytes_in, size_t begin_in, size_t end_in, bool binary,
              const std::string& file, const Eigen::Matrix4d& ecef_from_tile,
              const Eigen::Vector3d& rtc, Mesh* mesh, TilesetLoadStats* stats) {
  const std::string bytes = PrepareGltf(bytes_in, begin_in, end_in, binary);
  const size_t begin = 0, end = bytes.size();
  tinygltf::TinyGLTF loader;
  loader.SetImageLoader(KeepImageBytes, nullptr);
  tinygltf::Model model;
  std::string err, warn;
  const std::string base = fs::path(file).parent_path().string();
  bool ok;
  if (binary) {
    ok = loader.LoadBinaryFromMemory(&model, &err, &warn,
                                     reinterpret_cast<const unsigned char*>(bytes.data() + begin),
                                     static_cast<unsigned>(end - begin), base);
  } else {
    ok = loader.LoadASCIIFromString(&model, &err, &warn, bytes.data() + begin,
                                    static_cast<unsigned>(end - begin), base);
  }
  RIM_CHECK(ok) << "tile '" << file << "': the glTF does not read (" << (err.empty() ? warn : err)
                << ")";
  Eigen::Vector3d centre = rtc;
  auto crtc = model.extensions.find("CESIUM_RTC");
  if (crtc != model.extensions.end() && crtc->second.Has("center")) {
    const tinygltf::Value& c = crtc->second.Get("center");
    RIM_CHECK(c.IsArray() && c.ArrayLen() == 3) << "tile '" << file << "': CESIUM_RTC center";
    for (int i = 0; i < 3; ++i)
      centre[i] += c.Get(i).IsInt() ? c.Get(i).Get<int>() : c.Get(i).Get<double>();
  }
  for (const std::string& e : model.extensionsRequired) {
    if (e != "KHR_draco_mesh_compression" && e != "KHR_mesh_quantization" &&
        e != "KHR_texture_transform" && e != "CESIUM_RTC" && e != "KHR_materials_unlit")
      ++stats->skipped["glTF with required extension " + e + " (read without it)"];
  }
  Eigen::Matrix4d translate = Eigen::Matrix4d::Identity();
  translate.topRightCorner<3, 1>() = centre;
  RIM_CHECK(translate.allFinite()) << "tile '" << file << "': RTC centre is not finite";
  GltfReader(model, file, mesh, stats).Read(ecef_from_tile * translate * YUpToZUp());
}

void ReadTileBytes(const std::string& bytes, size_t begin, size_t end, const std::string& file,
                   const Eigen::Matrix4d& ecef_from_tile, Mesh* mesh, TilesetLoadStats* stats,
                   int depth) {
  RIM_CHECK(end >= begin + 4) << "tile '" << file << "' is truncated (" << end - begin << " bytes)";
  const std::string magic = bytes.substr(begin, 4);
  if (magic == "glTF") {
    ReadGltf(bytes, begin, end, true, file, ecef_from_tile, Eigen::Vector3d::Zero(), mesh, stats);
  } else if (magic == "b3dm") {
    RIM_CHECK(end - begin >= 28) << "tile '" << file
                                 << "': a b3dm header needs 28 bytes, the file has " << end - begin;
    const uint64_t length = U32(bytes, begin + 8);
    const uint64_t ft_json = U32(bytes, begin + 12), ft_bin = U32(bytes, begin + 16),
                   bt_json = U32(bytes, begin + 20), bt_bin = U32(bytes, begin + 24);
    RIM_CHECK(length <= end - begin && 28 + ft_json + ft_bin + bt_json + bt_bin <= length)
        << "tile '" << file << "': the b3dm header claims " << length << " bytes (tables "
        << ft_json << "+" << ft_bin << "+" << bt_json << "+" << bt_bin << ") but " << end - begin
        << " are there (truncated or a legacy b3dm header)";
    Eigen::Vector3d rtc = Eigen::Vector3d::Zero();
    if (ft_json > 0) {
      nlohmann::json ft;
      try {
        ft = nlohmann::json::parse(bytes.substr(begin + 28, ft_json));
      } catch (const nlohmann::json::exception& e) {
        RIM_FAIL() << "tile '" << file << "': the b3dm feature table is not JSON: " << e.what();
      }
      if (ft.contains("RTC_CENTER")) {
        const auto& c = ft["RTC_CENTER"];
        if (c.is_array() && c.size() == 3 && c[0].is_number() && c[1].is_number() &&
            c[2].is_number()) {
          rtc = {c[0].get<double>(), c[1].get<double>(), c[2].get<double>()};
        } else if (c.is_object() && c.contains("byteOffset") &&
                   c["byteOffset"].is_number_unsigned()) {
          const uint64_t off = c["byteOffset"].get<uint64_t>();
          RIM_CHECK(off + 12 <= ft_bin)
              << "tile '" << file << "': RTC_CENTER past the feature table";
          float v[3];
          std::memcpy(v, bytes.data() + begin + 28 + ft_json + off, 12);
          rtc = {v[0], v[1], v[2]};
        } else {
          RIM_FAIL() << "tile '" << file << "': RTC_CENTER must be 3 numbers, got " << c.dump();
        }
        RIM_CHECK(rtc.allFinite()) << "tile '" << file << "': RTC_CENTER is not finite";
      }
    }
    const size_t glb = begin + 28 + ft_json + ft_bin + bt_json + bt_bin;
    ReadGltf(bytes, glb, begin + length, true, file, ecef_from_tile, rtc, mesh, stats);
  } else if (magic == "cmpt") {
    RIM_CHECK(depth < 8) << "tile '" << file << "': composite tiles nested deeper than 8";
    RIM_CHECK(end - begin >= 16) << "tile '" << file << "': a cmpt header needs 16 bytes";
    const uint64_t length = U32(bytes, begin + 8), count = U32(bytes, begin + 12);
    RIM_CHECK(length <= end - begin) << "tile '" << file << "': the cmpt claims " << length
                                     << " bytes but " << end - begin << " are there (truncated)";
    size_t at = begin + 16;
    for (uint64_t i = 0; i < count; ++i) {
      RIM_CHECK(at + 12 <= begin + length) << "tile '" << file << "': inner tile " << i
                                           << " of the cmpt starts past its end (truncated)";
      const uint64_t inner = U32(bytes, at + 8);
      RIM_CHECK(inner >= 12 && at + inner <= begin + length)
          << "tile '" << file << "': inner tile " << i << " claims " << inner
          << " bytes past the cmpt's end (truncated)";
      ReadTileBytes(bytes, at, at + inner, file, ecef_from_tile, mesh, stats, depth + 1);
      at += inner;
    }
  } else if (magic == "pnts" || magic == "i3dm") {
    ++stats->skipped[magic == "pnts" ? "point clouds (pnts)" : "instanced models (i3dm)"];
  } else if (bytes[begin] == '{') {
    ReadGltf(bytes, begin, end, false, file, ecef_from_tile, Eigen::Vector3d::Zero(), mesh, stats);
  } else {
    RIM_FAIL() << "tile '" << file << "' is not a b3dm, glb, glTF, cmpt, pnts or i3dm file (magic '"
               << magic << "')";
  }
}

}  // namespace

void AppendTileContent(const std::string& path, const Eigen::Matrix4d& ecef_from_tile, Mesh* mesh,
                       TilesetLoadStats* stats) {
  TilesetLoadStats local;
  if (!stats) stats = &local;
  const std::string bytes = ReadFileToString(path);
  stats->bytes_read += bytes.size();
  ReadTileBytes(bytes, 0, bytes.size(), path, ecef_from_tile, mesh, stats, 0);
}

}  // namespace rim
