#include "data/render/renderer.h"

#include <embree3/rtcore.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <limits>
#include <string>
#include <thread>

#include "data/core/check.h"

namespace rim {

void RenderOptions::Check() const {
  RIM_CHECK(sun_in_enu.allFinite() && sun_in_enu.norm() > 0)
      << "sun direction must be a non-zero vector";
  RIM_CHECK(ambient >= 0 && diffuse >= 0) << "ambient and diffuse must be >= 0";
  RIM_CHECK_GE(threads, 0) << "threads must be >= 0";
}

struct Renderer::Impl {
  RTCDevice device = nullptr;
  RTCScene scene = nullptr;
};

namespace {

void ThrowIfEmbreeError(RTCDevice device, const char* what) {
  const RTCError err = rtcGetDeviceError(device);
  RIM_CHECK_EQ(err, RTC_ERROR_NONE)
      << "Embree error " << static_cast<int>(err) << " during " << what;
}

int ResolveThreads(int threads) {
  if (threads > 0) return threads;
  return std::max(1u, std::thread::hardware_concurrency());
}

}  // namespace

Renderer::Renderer(const Mesh& mesh, int build_threads)
    : mesh_(mesh), impl_(std::make_unique<Impl>()) {
  mesh.Check("renderer input");
  const std::string config = "threads=" + std::to_string(ResolveThreads(build_threads));
  impl_->device = rtcNewDevice(config.c_str());
  RIM_CHECK(impl_->device) << "cannot create the Embree device (error "
                           << static_cast<int>(rtcGetDeviceError(nullptr)) << ")";
  impl_->scene = rtcNewScene(impl_->device);
  rtcSetSceneBuildQuality(impl_->scene, RTC_BUILD_QUALITY_HIGH);
  RTCGeometry geom = rtcNewGeometry(impl_->device, RTC_GEOMETRY_TYPE_TRIANGLE);
  auto* vb = static_cast<float*>(rtcSetNewGeometryBuffer(
      geom, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3, 3 * sizeof(float), mesh.vertices.size()));
  auto* ib = static_cast<unsigned*>(rtcSetNewGeometryBuffer(
      geom, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3, 3 * sizeof(unsigned), mesh.faces.size()));
  ThrowIfEmbreeError(impl_->device, "buffer allocation");
  for (size_t i = 0; i < mesh.vertices.size(); ++i) {
    vb[3 * i] = mesh.vertices[i].x();
    vb[3 * i + 1] = mesh.vertices[i].y();
    vb[3 * i + 2] = mesh.vertices[i].z();
  }
  for (size_t f = 0; f < mesh.faces.size(); ++f) {
    for (int k = 0; k < 3; ++k) ib[3 * f + k] = static_cast<unsigned>(mesh.faces[f][k]);
  }
  rtcCommitGeometry(geom);
  rtcAttachGeometry(impl_->scene, geom);
  rtcReleaseGeometry(geom);
  rtcCommitScene(impl_->scene);
  ThrowIfEmbreeError(impl_->device, "BVH build");
}

Renderer::~Renderer() {
  if (impl_->scene) rtcReleaseScene(impl_->scene);
  if (impl_->device) rtcReleaseDevice(impl_->device);
}

RenderedView Renderer::Render(const PinholeCamera& camera, const Rigid3d& ecef_from_cam,
                              const RenderOptions& options) const {
  camera.Check();
  options.Check();
  const Mesh& mesh = mesh_;
  const Rigid3d area_from_cam = mesh.area.enu_from_ecef() * ecef_from_cam;
  const Eigen::Matrix3d r = area_from_cam.RotationMatrix();
  const Eigen::Vector3d c = area_from_cam.translation;
  const Eigen::Vector3d axis = r.col(2);  // optical axis in the area frame
  const Eigen::Matrix3d r_ecef_from_enu = mesh.area.ecef_from_enu_rotation();
  const Eigen::Vector3f sun = options.sun_in_enu.normalized().cast<float>();
  const Eigen::Vector3f bg = options.background * 255.0f;

  RenderedView out;
  out.width = camera.width;
  out.height = camera.height;
  const size_t n = static_cast<size_t>(camera.width) * camera.height;
  out.rgb.assign(n * 3, 0);
  out.depth.assign(n, std::numeric_limits<float>::quiet_NaN());
  out.xyz.assign(n * 3, std::numeric_limits<float>::quiet_NaN());

  const int threads = std::min(ResolveThreads(options.threads), camera.height);
  constexpr int kRowsPerTask = 4;
  std::atomic<int> next_row{0};
  std::atomic<int64_t> valid{0};
  RTCScene scene = impl_->scene;

  auto work = [&]() {
    RTCIntersectContext ctx;
    rtcInitIntersectContext(&ctx);
    ctx.flags = RTC_INTERSECT_CONTEXT_FLAG_COHERENT;
    int64_t local_valid = 0;
    for (;;) {
      const int row0 = next_row.fetch_add(kRowsPerTask);
      if (row0 >= camera.height) break;
      const int row1 = std::min(camera.height, row0 + kRowsPerTask);
      for (int row = row0; row < row1; ++row) {
        for (int col = 0; col < camera.width; ++col) {
          const Eigen::Vector3d d = r * camera.PixelRay(col, row);
          RTCRayHit rh;
          rh.ray.org_x = static_cast<float>(c.x());
          rh.ray.org_y = static_cast<float>(c.y());
          rh.ray.org_z = static_cast<float>(c.z());
          rh.ray.dir_x = static_cast<float>(d.x());
          rh.ray.dir_y = static_cast<float>(d.y());
          rh.ray.dir_z = static_cast<float>(d.z());
          rh.ray.tnear = 0.0f;
          rh.ray.tfar = std::numeric_limits<float>::infinity();
          rh.ray.mask = 0xFFFFFFFFu;
          rh.ray.flags = 0;
          rh.ray.time = 0.0f;
          rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
          rh.hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
          rtcIntersect1(scene, &ctx, &rh);
          const size_t p = static_cast<size_t>(row) * camera.width + col;
          uint8_t* rgb = &out.rgb[3 * p];
          if (rh.hit.geomID == RTC_INVALID_GEOMETRY_ID) {
            for (int k = 0; k < 3; ++k) rgb[k] = static_cast<uint8_t>(bg[k] + 0.5f);
            continue;
          }
          const unsigned f = rh.hit.primID;
          const Eigen::Vector3i& tri = mesh.faces[f];
          const float bu = rh.hit.u, bv = rh.hit.v, bw = 1.0f - bu - bv;
          // Surface point on the cast ray (double), then depth and the ECEF offset.
          const Eigen::Vector3d org(rh.ray.org_x, rh.ray.org_y, rh.ray.org_z),
              dir(rh.ray.dir_x, rh.ray.dir_y, rh.ray.dir_z);
          const Eigen::Vector3d x = org + static_cast<double>(rh.ray.tfar) * dir;
          out.depth[p] = static_cast<float>((x - c).dot(axis));
          const Eigen::Vector3d xe = r_ecef_from_enu * x;
          out.xyz[3 * p] = static_cast<float>(xe.x());
          out.xyz[3 * p + 1] = static_cast<float>(xe.y());
          out.xyz[3 * p + 2] = static_cast<float>(xe.z());
          ++local_valid;
          // Colour.
          const Material& m = mesh.materials[mesh.face_material[f]];
          Eigen::Vector3f color;
          if (m.texture >= 0) {
            const Eigen::Vector2f uv =
                bw * mesh.uvs[tri[0]] + bu * mesh.uvs[tri[1]] + bv * mesh.uvs[tri[2]];
            color = mesh.textures[m.texture].Sample(uv.x(), uv.y());
          } else {
            color = m.color;
          }
          if (m.vertex_colors) {
            color = color.cwiseProduct(bw * mesh.colors[tri[0]] + bu * mesh.colors[tri[1]] +
                                       bv * mesh.colors[tri[2]]);
          }
          if (options.shade) {
            Eigen::Vector3f ng(rh.hit.Ng_x, rh.hit.Ng_y, rh.hit.Ng_z);
            ng.normalize();
            if (ng.dot(d.cast<float>()) > 0) ng = -ng;
            color *= options.ambient + options.diffuse * std::max(0.0f, ng.dot(sun));
          }
          for (int k = 0; k < 3; ++k)
            rgb[k] = static_cast<uint8_t>(std::clamp(color[k] * 255.0f + 0.5f, 0.0f, 255.0f));
        }
      }
    }
    valid += local_valid;
  };
  if (threads <= 1) {
    work();
  } else {
    std::vector<std::thread> pool;
    for (int t = 0; t < threads; ++t) pool.emplace_back(work);
    for (auto& th : pool) th.join();
  }
  out.num_valid = valid.load();
  return out;
}

}  // namespace rim
