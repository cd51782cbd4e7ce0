// Embree 3 ray caster for reference views (Section 3.2 of the RIM paper): one primary ray per pixel
// through the pixel centre, on all cores. Per pixel it returns
//   - RGB: the surface colour (bilinear texture lookup, material colour, vertex colours; see
//     mesh.h), optionally Lambert-shaded; the background colour where the ray hits nothing;
//   - depth: z-depth along the optical axis in metres (the ray is C + depth * R K^-1 [u v 1]^T);
//   - the ECEF coordinate of the hit relative to the area origin, Eq. (2): M(u, v) - O_area,
//     float32 (relative coordinates keep float32 at sub-millimetre precision over kilometres).
// No-hit pixels are invalid: depth and coordinates are NaN.
//
// Output is deterministic: every pixel is computed independently from the same BVH, so the
// number of threads does not change a byte. Ray casting and surface points use the mesh's float32
// area frame; depth and coordinates are computed from the barycentric hit point in double.
#pragma once

#include <Eigen/Core>

#include <cmath>
#include <cstdint>
#include <memory>
#include <vector>

#include "data/geo/camera.h"
#include "data/geo/rigid3.h"
#include "data/mesh/mesh.h"

namespace rim {

struct RenderOptions {
  bool shade = false;  // Lambert shading (off: baked texture as in 3D Tiles)
  Eigen::Vector3d sun_in_enu{-0.4, -0.5, 0.77};  // direction towards the sun (normalised on use)
  float ambient = 0.55f;                         // shade = ambient + diffuse * max(0, n . sun)
  float diffuse = 0.6f;
  Eigen::Vector3f background{0.62f, 0.74f, 0.88f};  // RGB in [0, 1] for rays that hit nothing
  int threads = 0;                                  // 0: all hardware threads

  void Check() const;
};

struct RenderedView {
  int width = 0;
  int height = 0;
  std::vector<uint8_t> rgb;  // height * width * 3, row-major
  std::vector<float> depth;  // height * width, metres, NaN where invalid
  std::vector<float> xyz;    // height * width * 3, ECEF - area origin, NaN where invalid
  int64_t num_valid = 0;

  bool valid(int col, int row) const {
    return std::isfinite(depth[static_cast<size_t>(row) * width + col]);
  }
  double valid_fraction() const {
    return width * height > 0 ? static_cast<double>(num_valid) / (width * height) : 0.0;
  }
};

class Renderer {
 public:
  // Builds the BVH. `mesh` must outlive the renderer (its textures are read while rendering).
  explicit Renderer(const Mesh& mesh, int build_threads = 0);
  ~Renderer();
  Renderer(const Renderer&) = delete;
  Renderer& operator=(const Renderer&) = delete;

  const Mesh& mesh() const { return mesh_; }

  // Renders the view of a camera whose pose is world_from_cam with world = ECEF.
  RenderedView Render(const PinholeCamera& camera, const Rigid3d& ecef_from_cam,
                      const RenderOptions& options = {}) const;

 private:
  struct Impl;
  const Mesh& mesh_;
  std::unique_ptr<Impl> impl_;
};

}  // namespace rim
