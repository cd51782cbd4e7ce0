// The renderer on analytic scenes: a horizontal plane at a known height and a box on it. Depth and
// coordinates are checked against ray-plane intersections computed here, stored 3D points
// reproject onto their pixel centres, and output does not depend on the thread count.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>

#include "data/geo/attitude.h"
#include "data/render/renderer.h"

namespace rim {
namespace {

const Geodetic kOrigin{46.52, 6.57, 400.0};

// A square of side 2 * half at height z, with a 2 x 1 texture (black | white) spanning u in [0, 1]
// across x, or a flat material colour.
Mesh Plane(double half, double z, bool textured) {
  Mesh m;
  m.area = EnuFrame(kOrigin);
  m.vertices = {{float(-half), float(-half), float(z)},
                {float(half), float(-half), float(z)},
                {float(half), float(half), float(z)},
                {float(-half), float(half), float(z)}};
  m.faces = {{0, 1, 2}, {0, 2, 3}};
  m.face_material = {0, 0};
  Material mat;
  mat.color = {1.0f, 0.0f, 0.0f};
  if (textured) {
    m.uvs = {{0, 0}, {1, 0}, {1, 1}, {0, 1}};
    Texture t;
    t.width = 2;
    t.height = 1;
    t.rgb = {0, 0, 0, 255, 255, 255};
    m.textures.push_back(t);
    mat.texture = 0;
  }
  m.materials.push_back(mat);
  return m;
}

// Adds an axis-aligned box [x0, x1] x [y0, y1] x [z0, z1] (5 faces, no bottom).
void AddBox(Mesh* m, float x0, float y0, float x1, float y1, float z0, float z1) {
  const int v = static_cast<int>(m->vertices.size());
  const float xs[2] = {x0, x1}, ys[2] = {y0, y1}, zs[2] = {z0, z1};
  for (int k = 0; k < 8; ++k) m->vertices.emplace_back(xs[k & 1], ys[(k >> 1) & 1], zs[k >> 2]);
  if (!m->uvs.empty()) m->uvs.resize(m->vertices.size(), Eigen::Vector2f::Zero());
  const int quads[5][4] = {{4, 5, 7, 6}, {0, 1, 5, 4}, {1, 3, 7, 5}, {3, 2, 6, 7}, {2, 0, 4, 6}};
  Material gray;
  gray.color = {0.5f, 0.5f, 0.5f};
  const int mat = m->AddMaterial(gray);
  for (const auto& q : quads) {
    m->faces.emplace_back(v + q[0], v + q[1], v + q[2]);
    m->faces.emplace_back(v + q[0], v + q[2], v + q[3]);
    m->face_material.push_back(mat);
    m->face_material.push_back(mat);
  }
}

// Camera at ENU (x, y, z) of the area with the given attitude (in the ENU frame at the camera).
Rigid3d CameraAt(const EnuFrame& area, const Eigen::Vector3d& enu, const YawPitchRoll& ypr) {
  const Geodetic g = area.EnuToGeodetic(enu);
  return EcefFromCamPose(g, ypr);
}

TEST(Renderer, PlaneDepthAndCoordinatesWithin1mm) {
  const Mesh m = Plane(3000, 12.0, false);
  const Renderer renderer(m, 2);
  const PinholeCamera cam = PinholeCamera::FromHorizontalFov(96, 64, 60.0);
  for (const YawPitchRoll ypr :
       {YawPitchRoll{0, -90, 0}, YawPitchRoll{35, -60, 4}, YawPitchRoll{-120, -75, 0}}) {
    const Rigid3d ecef_from_cam = CameraAt(m.area, {40, -25, 450}, ypr);
    const RenderedView v = renderer.Render(cam, ecef_from_cam);
    ASSERT_EQ(v.num_valid, 96 * 64);
    const Rigid3d area_from_cam = m.area.enu_from_ecef() * ecef_from_cam;
    double max_depth_err = 0, max_xyz_err = 0;
    for (int row = 0; row < cam.height; ++row) {
      for (int col = 0; col < cam.width; ++col) {
        const Eigen::Vector3d d = area_from_cam.rotation * cam.PixelRay(col, row);
        const Eigen::Vector3d c = area_from_cam.translation;
        const double t = (12.0 - c.z()) / d.z();  // ray-plane intersection; t is the z-depth
        const Eigen::Vector3d x = c + t * d;
        const size_t p = static_cast<size_t>(row) * cam.width + col;
        max_depth_err = std::max(max_depth_err, std::abs(v.depth[p] - t));
        const Eigen::Vector3d expected = m.area.EnuToEcefOffset(x);
        const Eigen::Vector3d got(v.xyz[3 * p], v.xyz[3 * p + 1], v.xyz[3 * p + 2]);
        max_xyz_err = std::max(max_xyz_err, (got - expected).norm());
        ASSERT_EQ(v.rgb[3 * p], 255);
        ASSERT_EQ(v.rgb[3 * p + 1], 0);
      }
    }
    EXPECT_LT(max_depth_err, 1e-3) << "yaw " << ypr.yaw_deg;
    EXPECT_LT(max_xyz_err, 1e-3) << "yaw " << ypr.yaw_deg;
  }
  // Nadir camera 438 m above the plane: every depth is 438 m.
  const RenderedView nadir = renderer.Render(cam, CameraAt(m.area, {0, 0, 450}, {0, -90, 0}));
  for (float d : nadir.depth) ASSERT_NEAR(d, 438.0, 1e-3);
}

TEST(Renderer, BoxReprojectsWithinHalfAPixel) {
  Mesh m = Plane(2000, 0.0, false);
  AddBox(&m, -20, -20, 20, 20, 0, 30);
  const Renderer renderer(m, 2);
  const PinholeCamera cam = PinholeCamera::FromHorizontalFov(120, 80, 50.0);
  const Rigid3d ecef_from_cam = CameraAt(m.area, {5, -160, 220}, {0, -55, 0});
  const RenderedView v = renderer.Render(cam, ecef_from_cam);
  const Rigid3d cam_from_ecef = ecef_from_cam.Inverse();
  int roof = 0, wall = 0, ground = 0;
  double max_err_px = 0;
  for (int row = 0; row < cam.height; ++row) {
    for (int col = 0; col < cam.width; ++col) {
      ASSERT_TRUE(v.valid(col, row));
      const size_t p = static_cast<size_t>(row) * cam.width + col;
      const Eigen::Vector3d rel(v.xyz[3 * p], v.xyz[3 * p + 1], v.xyz[3 * p + 2]);
      const Eigen::Vector3d x_ecef = m.area.origin_ecef() + rel;
      const Eigen::Vector3d x_cam = cam_from_ecef * x_ecef;
      EXPECT_NEAR(x_cam.z(), v.depth[p], 2e-3);
      const Eigen::Vector2d uv = cam.Project(x_cam);
      max_err_px = std::max(max_err_px, (uv - Eigen::Vector2d(col + 0.5, row + 0.5)).norm());
      const Eigen::Vector3d x = m.area.EcefToEnu(x_ecef);
      if (std::abs(x.z() - 30) < 1e-3)
        ++roof;
      else if (std::abs(x.z()) < 1e-3)
        ++ground;
      else if (std::abs(x.y() + 20) < 1e-3)
        ++wall;  // the south wall faces the camera
    }
  }
  EXPECT_LT(max_err_px, 0.5);
  EXPECT_LT(max_err_px, 0.01);  // in practice float precision, far below the bound
  EXPECT_GT(roof, 50);
  EXPECT_GT(wall, 50);
  EXPECT_GT(ground, 1000);
  EXPECT_EQ(roof + wall + ground, cam.width * cam.height);
  // The centre ray hits the box: depth from the analytic intersection with the south wall or roof.
  const Rigid3d area_from_cam = m.area.enu_from_ecef() * ecef_from_cam;
  const Eigen::Vector3d c = area_from_cam.translation,
                        d = area_from_cam.rotation * cam.PixelRay(60, 40);
  const double t_wall = (-20 - c.y()) / d.y(), t_roof = (30 - c.z()) / d.z();
  const Eigen::Vector3d at_wall = c + t_wall * d;
  const double t = (at_wall.z() >= 0 && at_wall.z() <= 30) ? t_wall : t_roof;
  EXPECT_NEAR(v.depth[40 * 120 + 60], t, 1e-3);
}

TEST(Renderer, NoHitPixelsAreInvalid) {
  const Mesh m = Plane(500, 0.0, false);
  const Renderer renderer(m, 1);
  const PinholeCamera cam = PinholeCamera::FromHorizontalFov(64, 48, 60.0);
  RenderOptions opt;
  opt.background = {0.0f, 0.0f, 1.0f};
  // Looking at the horizon: the upper half sees sky.
  const RenderedView v = renderer.Render(cam, CameraAt(m.area, {0, 0, 50}, {0, 0, 0}), opt);
  EXPECT_GT(v.num_valid, 0);
  EXPECT_LT(v.num_valid, 64 * 48 / 2 + 1);
  EXPECT_FALSE(v.valid(10, 0));
  EXPECT_TRUE(std::isnan(v.depth[10]));
  EXPECT_TRUE(std::isnan(v.xyz[30]));
  EXPECT_EQ(v.rgb[2], 255);
  EXPECT_TRUE(v.valid(10, 47));
  int64_t count = 0;
  for (float d : v.depth) count += std::isfinite(d);
  EXPECT_EQ(count, v.num_valid);
}

TEST(Renderer, BilinearTexture) {
  const double half = 100;
  const Mesh m = Plane(half, 0.0, true);
  const Renderer renderer(m, 2);
  const PinholeCamera cam = PinholeCamera::FromHorizontalFov(64, 64, 40.0);
  const Rigid3d ecef_from_cam = CameraAt(m.area, {0, 0, 200}, {0, -90, 0});
  const RenderedView v = renderer.Render(cam, ecef_from_cam);
  const Rigid3d cam_from_area = (m.area.enu_from_ecef() * ecef_from_cam).Inverse();
  int checked = 0;
  for (int row = 0; row < 64; ++row) {
    for (int col = 0; col < 64; ++col) {
      const size_t p = static_cast<size_t>(row) * 64 + col;
      const Eigen::Vector3d x = m.area.enu_from_ecef().rotation *
                                Eigen::Vector3d(v.xyz[3 * p], v.xyz[3 * p + 1], v.xyz[3 * p + 2]);
      const double u = (x.x() + half) / (2 * half);
      if (u < 0.26 || u > 0.74) continue;
      // Between the texel centres (u = 0.25 and 0.75) the value ramps linearly from 0 to 255.
      const double expected = 255.0 * (u - 0.25) / 0.5;
      EXPECT_NEAR(v.rgb[3 * p], expected, 1.0) << col << "," << row;
      ++checked;
    }
  }
  EXPECT_GT(checked, 500);
  (void)cam_from_area;
}

TEST(Renderer, DeterministicAcrossThreadCounts) {
  Mesh m = Plane(400, 0.0, true);
  AddBox(&m, -30, -10, 10, 40, 0, 25);
  AddBox(&m, 20, -50, 60, -20, 0, 45);
  const Renderer renderer(m, 2);
  const PinholeCamera cam = PinholeCamera::FromHorizontalFov(80, 60, 70.0);
  const Rigid3d pose = CameraAt(m.area, {10, -120, 150}, {10, -50, 3});
  RenderOptions one, many;
  one.threads = 1;
  many.threads = 3;
  one.shade = many.shade = true;
  const RenderedView a = renderer.Render(cam, pose, one), b = renderer.Render(cam, pose, many);
  EXPECT_EQ(a.rgb, b.rgb);
  EXPECT_EQ(0, std::memcmp(a.depth.data(), b.depth.data(), a.depth.size() * sizeof(float)));
  EXPECT_EQ(0, std::memcmp(a.xyz.data(), b.xyz.data(), a.xyz.size() * sizeof(float)));
}

}  // namespace
}  // namespace rim
