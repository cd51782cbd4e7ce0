#include "data/mesh/mesh.h"

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <cmath>
#include <filesystem>
#include <iomanip>
#include <ostream>

#include "data/core/check.h"
#include "data/core/fs.h"
#include "data/mesh/load.h"

namespace rim {

Eigen::Vector3f Texture::Sample(float u, float v) const {
  const float x = u * width - 0.5f, y = (1.0f - v) * height - 0.5f;
  const float fx = std::floor(x), fy = std::floor(y);
  const float ax = x - fx, ay = y - fy;
  auto wrap = [](int i, int n) {
    i %= n;
    return i < 0 ? i + n : i;
  };
  const int x0 = wrap(static_cast<int>(fx), width), x1 = wrap(static_cast<int>(fx) + 1, width);
  const int y0 = wrap(static_cast<int>(fy), height), y1 = wrap(static_cast<int>(fy) + 1, height);
  const uint8_t* p00 = &rgb[(static_cast<size_t>(y0) * width + x0) * 3];
  const uint8_t* p01 = &rgb[(static_cast<size_t>(y0) * width + x1) * 3];
  const uint8_t* p10 = &rgb[(static_cast<size_t>(y1) * width + x0) * 3];
  const uint8_t* p11 = &rgb[(static_cast<size_t>(y1) * width + x1) * 3];
  Eigen::Vector3f c;
  for (int k = 0; k < 3; ++k) {
    const float top = p00[k] + ax * (p01[k] - p00[k]);
    const float bottom = p10[k] + ax * (p11[k] - p10[k]);
    c[k] = (top + ay * (bottom - top)) * (1.0f / 255.0f);
  }
  return c;
}

void Mesh::Check(const std::string& what) const {
  RIM_CHECK(!faces.empty()) << "mesh '" << what << "' has no triangles";
  RIM_CHECK(!vertices.empty()) << "mesh '" << what << "' has no vertices";
  for (size_t i = 0; i < vertices.size(); ++i) {
    RIM_CHECK(vertices[i].allFinite()) << "mesh '" << what << "': vertex " << i
                                       << " is not finite (" << vertices[i].transpose() << ")";
  }
  const int n = static_cast<int>(vertices.size());
  for (size_t f = 0; f < faces.size(); ++f) {
    const Eigen::Vector3i& t = faces[f];
    RIM_CHECK(t.minCoeff() >= 0 && t.maxCoeff() < n)
        << "mesh '" << what << "': face " << f << " indexes a vertex out of range ("
        << t.transpose() << ", " << n << " vertices)";
  }
  RIM_CHECK(uvs.empty() || uvs.size() == vertices.size())
      << "mesh '" << what << "': uv count != vertex count";
  RIM_CHECK(colors.empty() || colors.size() == vertices.size())
      << "mesh '" << what << "': colour count != vertex count";
  RIM_CHECK_EQ(face_material.size(), faces.size())
      << "mesh '" << what << "': one material index per face needed";
  for (size_t f = 0; f < faces.size(); ++f) {
    RIM_CHECK(face_material[f] >= 0 && face_material[f] < static_cast<int>(materials.size()))
        << "mesh '" << what << "': face " << f << " has material " << face_material[f] << " of "
        << materials.size();
  }
  for (const Material& m : materials) {
    RIM_CHECK(m.texture < static_cast<int>(textures.size()))
        << "mesh '" << what << "': material '" << m.name << "' refers to missing texture "
        << m.texture;
    RIM_CHECK(m.texture < 0 || !uvs.empty())
        << "mesh '" << what << "': material '" << m.name
        << "' is textured but the mesh has no texture coordinates";
    RIM_CHECK(!m.vertex_colors || !colors.empty()) << "mesh '" << what << "': material '" << m.name
                                                   << "' uses vertex colours but the mesh has none";
  }
  for (const Texture& t : textures) {
    RIM_CHECK(t.width > 0 && t.height > 0 &&
              t.rgb.size() == static_cast<size_t>(t.width) * t.height * 3)
        << "mesh '" << what << "': malformed texture " << t.width << "x" << t.height;
  }
}

Eigen::AlignedBox3f Mesh::Bounds() const {
  Eigen::AlignedBox3f box;
  for (const auto& v : vertices) box.extend(v);
  return box;
}

int Mesh::AddMaterial(const Material& m) {
  materials.push_back(m);
  return static_cast<int>(materials.size()) - 1;
}

void Mesh::Append(const Mesh& o) {
  const int v0 = static_cast<int>(vertices.size());
  const int m0 = static_cast<int>(materials.size());
  const int t0 = static_cast<int>(textures.size());
  const bool need_uv = !uvs.empty() || !o.uvs.empty();
  const bool need_col = !colors.empty() || !o.colors.empty();
  if (need_uv) {
    uvs.resize(vertices.size(), Eigen::Vector2f::Zero());
    if (o.uvs.empty()) {
      uvs.resize(vertices.size() + o.vertices.size(), Eigen::Vector2f::Zero());
    } else {
      uvs.insert(uvs.end(), o.uvs.begin(), o.uvs.end());
    }
  }
  if (need_col) {
    colors.resize(vertices.size(), Eigen::Vector3f::Ones());
    if (o.colors.empty()) {
      colors.resize(vertices.size() + o.vertices.size(), Eigen::Vector3f::Ones());
    } else {
      colors.insert(colors.end(), o.colors.begin(), o.colors.end());
    }
  }
  vertices.insert(vertices.end(), o.vertices.begin(), o.vertices.end());
  for (const auto& f : o.faces) faces.push_back(f + Eigen::Vector3i::Constant(v0));
  for (int m : o.face_material) face_material.push_back(m + m0);
  for (Material m : o.materials) {
    if (m.texture >= 0) m.texture += t0;
    materials.push_back(m);
  }
  textures.insert(textures.end(), o.textures.begin(), o.textures.end());
}

void SaveMeshObj(const Mesh& mesh, const std::string& path) {
  namespace fs = std::filesystem;
  mesh.Check(path);
  const fs::path p(path);
  const std::string stem = p.stem().string();
  const fs::path dir = p.has_parent_path() ? p.parent_path() : fs::path(".");
  if (!dir.empty()) fs::create_directories(dir);
  // Textures.
  std::vector<std::string> tex_names;
  for (size_t t = 0; t < mesh.textures.size(); ++t) {
    const Texture& tex = mesh.textures[t];
    cv::Mat rgb(tex.height, tex.width, CV_8UC3, const_cast<uint8_t*>(tex.rgb.data())), bgr;
    cv::cvtColor(rgb, bgr, cv::COLOR_RGB2BGR);
    std::vector<uint8_t> png;
    RIM_CHECK(cv::imencode(".png", bgr, png))
        << "cannot encode texture " << t << " of '" << path << "'";
    tex_names.push_back(stem + "_tex" + std::to_string(t) + ".png");
    WriteFileAtomic((dir / tex_names.back()).string(), std::string(png.begin(), png.end()));
  }
  WriteFileAtomic((dir / (stem + ".mtl")).string(), [&](std::ostream& out) {
    for (size_t m = 0; m < mesh.materials.size(); ++m) {
      const Material& mat = mesh.materials[m];
      out << "newmtl m" << m << "\n";
      out << "Kd " << mat.color.x() << " " << mat.color.y() << " " << mat.color.z() << "\n";
      if (mat.texture >= 0) out << "map_Kd " << tex_names[mat.texture] << "\n";
      out << "\n";
    }
  });
  WriteFileAtomic(path, [&](std::ostream& out) {
    out << std::setprecision(9);
    out << "# RIM mesh: ENU metres at the area origin (see " << stem << ".georef.json)\n";
    out << "mtllib " << stem << ".mtl\n";
    const bool has_col = !mesh.colors.empty();
    for (size_t i = 0; i < mesh.vertices.size(); ++i) {
      const auto& v = mesh.vertices[i];
      out << "v " << v.x() << " " << v.y() << " " << v.z();
      if (has_col)
        out << " " << mesh.colors[i].x() << " " << mesh.colors[i].y() << " " << mesh.colors[i].z();
      out << "\n";
    }
    const bool has_uv = !mesh.uvs.empty();
    if (has_uv) {
      for (const auto& t : mesh.uvs) out << "vt " << t.x() << " " << t.y() << "\n";
    }
    int current = -1;
    for (size_t f = 0; f < mesh.faces.size(); ++f) {
      if (mesh.face_material[f] != current) {
        current = mesh.face_material[f];
        out << "usemtl m" << current << "\n";
      }
      const auto& t = mesh.faces[f];
      out << "f";
      for (int k = 0; k < 3; ++k) {
        out << " " << t[k] + 1;
        if (has_uv) out << "/" << t[k] + 1;
      }
      out << "\n";
    }
  });
  Georeference g;
  g.origin = mesh.area.origin();
  g.up_axis = UpAxis::kZ;
  g.WriteJsonFile((dir / (stem + ".georef.json")).string());
}

}  // namespace rim
