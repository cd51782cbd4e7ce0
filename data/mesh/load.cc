#include "data/mesh/load.h"

#include <assimp/Importer.hpp>
#include <assimp/postprocess.h>
#include <assimp/scene.h>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <cctype>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <iomanip>
#include <map>

#include "data/core/check.h"
#include "data/core/fs.h"
#include "data/core/image_file.h"

namespace rim {
namespace fs = std::filesystem;

UpAxis ParseUpAxis(const std::string& s) {
  if (s == "auto") return UpAxis::kAuto;
  if (s == "y") return UpAxis::kY;
  if (s == "z") return UpAxis::kZ;
  RIM_FAIL() << "up axis must be auto, y or z, got '" << s << "'";
}

Georeference Georeference::FromJsonFile(const std::string& path) {
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(ReadFileToString(path));
  } catch (const nlohmann::json::exception& e) {
    RIM_FAIL() << "georeference '" << path << "' is not valid JSON: " << e.what();
  }
  Georeference g;
  try {
    if (j.contains("origin")) {
      const auto& o = j.at("origin");
      g.origin =
          Geodetic{o.at("lat").get<double>(), o.at("lon").get<double>(), o.at("h").get<double>()};
    }
    if (j.contains("local_to_ecef")) {
      const auto& m = j.at("local_to_ecef");
      RIM_CHECK(m.is_array() && m.size() == 16)
          << "georeference '" << path << "': local_to_ecef needs 16 numbers";
      Eigen::Matrix4d mat;
      for (int i = 0; i < 16; ++i) mat(i / 4, i % 4) = m.at(i).get<double>();
      RIM_CHECK(mat.allFinite()) << "georeference '" << path << "': local_to_ecef is not finite";
      g.local_to_ecef = mat;
    }
    if (j.contains("up_axis")) g.up_axis = ParseUpAxis(j.at("up_axis").get<std::string>());
  } catch (const nlohmann::json::exception& e) {
    RIM_FAIL() << "georeference '" << path << "': " << e.what();
  }
  RIM_CHECK(!g.empty()) << "georeference '" << path
                        << "' has neither \"origin\" nor \"local_to_ecef\"";
  return g;
}

void Georeference::WriteJsonFile(const std::string& path) const {
  nlohmann::json j;
  if (origin)
    j["origin"] = {{"lat", origin->lat_deg}, {"lon", origin->lon_deg}, {"h", origin->h_m}};
  if (local_to_ecef) {
    std::vector<double> m;
    for (int i = 0; i < 16; ++i) m.push_back((*local_to_ecef)(i / 4, i % 4));
    j["local_to_ecef"] = m;
  }
  j["up_axis"] = up_axis == UpAxis::kY ? "y" : up_axis == UpAxis::kZ ? "z" : "auto";
  WriteFileAtomic(path, j.dump(2) + "\n");
}

namespace {

std::string Lower(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(), [](unsigned char c) { return std::tolower(c); });
  return s;
}

bool DecodeImage(const cv::Mat& encoded_or_bgr, bool encoded, Texture* out) {
  cv::Mat bgr = encoded ? cv::imdecode(encoded_or_bgr, cv::IMREAD_COLOR) : encoded_or_bgr;
  if (bgr.empty()) return false;
  cv::Mat rgb;
  cv::cvtColor(bgr, rgb, cv::COLOR_BGR2RGB);
  out->width = rgb.cols;
  out->height = rgb.rows;
  out->rgb.assign(rgb.data, rgb.data + rgb.total() * 3);
  return true;
}

// Loads a material's texture (embedded or a file beside the mesh); false when it cannot.
bool LoadTexture(const aiScene* scene, const std::string& mesh_path, std::string tex_path,
                 Texture* out) {
  if (const aiTexture* emb = scene->GetEmbeddedTexture(tex_path.c_str())) {
    if (emb->mHeight == 0) {
      cv::Mat buf(1, static_cast<int>(emb->mWidth), CV_8UC1, reinterpret_cast<void*>(emb->pcData));
      return DecodeImage(buf, true, out);
    }
    cv::Mat bgra(static_cast<int>(emb->mHeight), static_cast<int>(emb->mWidth), CV_8UC4,
                 reinterpret_cast<void*>(emb->pcData)),
        bgr;
    cv::cvtColor(bgra, bgr, cv::COLOR_BGRA2BGR);
    return DecodeImage(bgr, false, out);
  }
  std::replace(tex_path.begin(), tex_path.end(), '\\', '/');
  fs::path p(tex_path);
  if (p.is_relative()) p = fs::path(mesh_path).parent_path() / p;
  if (!fs::exists(p)) return false;
  ProbeImageFile(p.string());  // a truncated or huge texture is an error naming it, not grey
  return DecodeImage(cv::imread(p.string(), cv::IMREAD_COLOR), false, out);
}

// Checks that assimp is not told to trust: a GLB whose header or chunk lengths exceed the file
// (a 47-byte file claiming a 4 GB chunk took 4.4 GB before "No suitable reader found") is refused
// before it is read; an OBJ whose material library is missing warns (it renders grey).
void CheckMeshFile(const std::string& path, const std::string& ext) {
  const uint64_t size = FileSize(path);
  if (ext == ".glb") {
    std::ifstream in(path, std::ios::binary);
    auto u32 = [&](uint64_t at) {
      unsigned char b[4] = {0, 0, 0, 0};
      in.seekg(static_cast<std::streamoff>(at));
      in.read(reinterpret_cast<char*>(b), 4);
      RIM_CHECK(in.gcount() == 4) << "mesh '" << path << "' is truncated: a GLB header at byte "
                                  << at << " ends the file (" << size << " bytes)";
      return uint32_t(b[0]) | uint32_t(b[1]) << 8 | uint32_t(b[2]) << 16 | uint32_t(b[3]) << 24;
    };
    RIM_CHECK(size >= 12 && u32(0) == 0x46546C67u)
        << "mesh '" << path << "' is not a GLB file (no 'glTF' header)";
    const uint64_t total = u32(8);
    RIM_CHECK(total <= size) << "mesh '" << path << "' claims " << total
                             << " bytes but the file has " << size << " (truncated or corrupt GLB)";
    for (uint64_t at = 12; at < total;) {
      const uint64_t length = u32(at);
      RIM_CHECK(at + 8 + length <= total)
          << "mesh '" << path << "': GLB chunk at byte " << at << " claims " << length
          << " bytes but only " << (total > at + 8 ? total - at - 8 : 0)
          << " remain (truncated or corrupt GLB)";
      at += 8 + length;
    }
  } else if (ext == ".obj") {
    std::ifstream in(path);
    std::string line;
    while (std::getline(in, line)) {
      if (line.rfind("mtllib", 0) != 0 || line.size() < 7 ||
          !std::isspace(static_cast<unsigned char>(line[6])))
        continue;
      std::string name = line.substr(7);
      while (!name.empty() && std::isspace(static_cast<unsigned char>(name.back())))
        name.pop_back();
      while (!name.empty() && std::isspace(static_cast<unsigned char>(name.front())))
        name.erase(0, 1);
      const fs::path lib = fs::path(path).parent_path() / name;
      if (!name.empty() && !fs::exists(lib)) {
        spdlog::warn(
            "mesh '{}': material library '{}' not found; its materials and textures are missing "
            "(the "
            "mesh renders in a flat grey)",
            path, lib.string());
      }
    }
  }
}

}  // namespace

Mesh LoadMesh(const std::string& path, const Georeference& georef_in) {
  RIM_CHECK(fs::exists(path)) << "mesh file '" << path << "' does not exist";
  const std::string ext = Lower(fs::path(path).extension().string());
  Assimp::Importer importer;
  RIM_CHECK(!ext.empty() && importer.IsExtensionSupported(ext))
      << "mesh '" << path << "': unsupported format '" << ext << "' (use OBJ, PLY, glTF or GLB)";

  Georeference georef = georef_in;
  if (georef.empty()) {
    const fs::path side =
        fs::path(path).parent_path() / (fs::path(path).stem().string() + ".georef.json");
    RIM_CHECK(fs::exists(side)) << "mesh '" << path
                                << "' has no georeference: pass an origin or a local-to-ECEF "
                                << "transform, or put one in '" << side.string() << "'";
    georef = Georeference::FromJsonFile(side.string());
  }
  UpAxis up = georef.up_axis;
  if (up == UpAxis::kAuto) up = (ext == ".gltf" || ext == ".glb") ? UpAxis::kY : UpAxis::kZ;

  CheckMeshFile(path, ext);
  const aiScene* scene =
      importer.ReadFile(path, aiProcess_Triangulate | aiProcess_JoinIdenticalVertices |
                                  aiProcess_PreTransformVertices | aiProcess_SortByPType);
  RIM_CHECK(scene && scene->mRootNode)
      << "mesh '" << path << "' cannot be read: " << importer.GetErrorString();

  // Model -> ECEF (double), then the area frame.
  Eigen::Matrix4d model_to_ecef = Eigen::Matrix4d::Identity();
  Eigen::Matrix3d up_fix = Eigen::Matrix3d::Identity();
  if (up == UpAxis::kY) up_fix << 1, 0, 0, 0, 0, -1, 0, 1, 0;  // (x, y, z) -> (x, -z, y)
  std::vector<Eigen::Vector3d> model_points;
  for (unsigned m = 0; m < scene->mNumMeshes; ++m) {
    const aiMesh* am = scene->mMeshes[m];
    for (unsigned i = 0; i < am->mNumVertices; ++i) {
      const aiVector3D& v = am->mVertices[i];
      const Eigen::Vector3d p(v.x, v.y, v.z);
      RIM_CHECK(p.allFinite()) << "mesh '" << path << "': vertex " << i << " of sub-mesh " << m
                               << " is not finite (" << p.transpose() << ")";
      model_points.push_back(up_fix * p);
    }
  }
  Mesh mesh;
  if (georef.local_to_ecef) {
    model_to_ecef = *georef.local_to_ecef;
    if (georef.origin) {
      mesh.area = EnuFrame(*georef.origin);
    } else {
      Eigen::AlignedBox3d box;
      for (const auto& p : model_points) box.extend(p);
      RIM_CHECK(!box.isEmpty()) << "mesh '" << path << "' has no vertices";
      const Eigen::Vector3d c = box.center();
      mesh.area = EnuFrame::FromEcef((model_to_ecef * c.homogeneous()).head<3>());
    }
  } else {
    mesh.area = EnuFrame(*georef.origin);
    model_to_ecef = mesh.area.ecef_from_enu().Matrix4();
  }
  const Eigen::Matrix4d area_from_model = mesh.area.enu_from_ecef().Matrix4() * model_to_ecef;

  std::map<std::string, int> texture_index;
  size_t next_point = 0;
  for (unsigned m = 0; m < scene->mNumMeshes; ++m) {
    const aiMesh* am = scene->mMeshes[m];
    const int v0 = static_cast<int>(mesh.vertices.size());
    // Material of this sub-mesh.
    Material mat;
    const aiMaterial* amat = scene->mMaterials[am->mMaterialIndex];
    aiString name;
    if (amat->Get(AI_MATKEY_NAME, name) == AI_SUCCESS) mat.name = name.C_Str();
    aiColor4D col;
    if (amat->Get(AI_MATKEY_BASE_COLOR, col) == AI_SUCCESS ||
        amat->Get(AI_MATKEY_COLOR_DIFFUSE, col) == AI_SUCCESS) {
      mat.color = Eigen::Vector3f(col.r, col.g, col.b);
    }
    aiString tex;
    const bool has_tex = amat->GetTexture(aiTextureType_DIFFUSE, 0, &tex) == AI_SUCCESS ||
                         amat->GetTexture(aiTextureType_BASE_COLOR, 0, &tex) == AI_SUCCESS;
    if (has_tex && am->HasTextureCoords(0)) {
      const std::string key = tex.C_Str();
      auto it = texture_index.find(key);
      if (it == texture_index.end()) {
        Texture t;
        if (LoadTexture(scene, path, key, &t)) {
          mesh.textures.push_back(std::move(t));
          it = texture_index.emplace(key, static_cast<int>(mesh.textures.size()) - 1).first;
        } else {
          spdlog::warn(
              "mesh '{}': texture '{}' of material '{}' not found or unreadable; using the "
              "material colour",
              path, key, mat.name);
          it = texture_index.emplace(key, -1).first;
        }
      }
      mat.texture = it->second;
    }
    if (am->HasVertexColors(0)) {
      mat.vertex_colors = true;
      if (mat.texture < 0) mat.color = Eigen::Vector3f::Ones();
    }
    const int mat_index = mesh.AddMaterial(mat);

    for (unsigned i = 0; i < am->mNumVertices; ++i) {
      const Eigen::Vector3d p =
          (area_from_model * model_points[next_point++].homogeneous()).head<3>();
      mesh.vertices.push_back(p.cast<float>());
    }
    if (am->HasTextureCoords(0)) {
      mesh.uvs.resize(v0, Eigen::Vector2f::Zero());
      for (unsigned i = 0; i < am->mNumVertices; ++i) {
        mesh.uvs.emplace_back(am->mTextureCoords[0][i].x, am->mTextureCoords[0][i].y);
      }
    }
    if (am->HasVertexColors(0)) {
      mesh.colors.resize(v0, Eigen::Vector3f::Ones());
      for (unsigned i = 0; i < am->mNumVertices; ++i) {
        const aiColor4D& c = am->mColors[0][i];
        mesh.colors.emplace_back(c.r, c.g, c.b);
      }
    }
    for (unsigned f = 0; f < am->mNumFaces; ++f) {
      const aiFace& face = am->mFaces[f];
      if (face.mNumIndices != 3) continue;  // points and lines
      mesh.faces.emplace_back(v0 + face.mIndices[0], v0 + face.mIndices[1], v0 + face.mIndices[2]);
      mesh.face_material.push_back(mat_index);
    }
  }
  if (!mesh.uvs.empty()) mesh.uvs.resize(mesh.vertices.size(), Eigen::Vector2f::Zero());
  if (!mesh.colors.empty()) mesh.colors.resize(mesh.vertices.size(), Eigen::Vector3f::Ones());
  mesh.Check(path);
  spdlog::debug("mesh '{}': {} vertices, {} triangles, {} materials, {} textures", path,
                mesh.vertices.size(), mesh.faces.size(), mesh.materials.size(),
                mesh.textures.size());
  return mesh;
}

}  // namespace rim
