#include "data/dbbuild/flight.h"

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <random>

#include "data/core/check.h"
#include "data/core/fs.h"
#include "data/core/lock.h"
#include "data/core/progress.h"
#include "data/db/coord_map.h"
#include "data/geo/attitude.h"

namespace rim {
namespace fs = std::filesystem;

void FlightOptions::Check() const {
  camera.Check();
  RIM_CHECK_GT(num_images, 0) << "--num (images of the flight) must be positive";
  RIM_CHECK_LE(num_images, kMaxFlightImages)
      << "--num (images of the flight) is at most " << kMaxFlightImages
      << "; simulate a longer flight as several query sets (other --seed)";
  RIM_CHECK(altitude_max_m >= altitude_min_m && pitch_max_deg >= pitch_min_deg)
      << "empty altitude or pitch range";
  RIM_CHECK(pitch_min_deg >= -90 && pitch_max_deg <= 0) << "pitch range must be within [-90, 0]";
  RIM_CHECK_GT(step_m, 0) << "step must be positive";
  RIM_CHECK(exposure_min > 0 && exposure_max >= exposure_min) << "bad exposure range";
  RIM_CHECK(jpeg_min >= 1 && jpeg_max <= 100 && jpeg_max >= jpeg_min) << "bad JPEG quality range";
}

std::vector<QueryRow> SimulateFlight(const Renderer& renderer, double half_size_m,
                                     const std::string& dir, const FlightOptions& o) {
  o.Check();
  const EnuFrame& area = renderer.mesh().area;
  const double lim = half_size_m - o.margin_m;
  RIM_CHECK_GT(lim, 0) << "area half-size " << half_size_m << " m leaves no room for a "
                       << o.margin_m << " m margin";
  const OutputLock lock = OutputLock::Folder(dir, "rim queries");
  fs::create_directories(fs::path(dir) / "images");
  std::mt19937_64 rng(o.seed);
  auto uni = [&rng](double a, double b) {
    return a + (b - a) * ((rng() >> 11) * (1.0 / 9007199254740992.0));
  };
  // A random walk of straight legs between waypoints inside the area.
  Eigen::Vector2d p(uni(-lim, lim), uni(-lim, lim)), target(uni(-lim, lim), uni(-lim, lim));
  const double alt_phase = uni(0, 6.283), pitch_phase = uni(0, 6.283);
  std::vector<QueryRow> rows;
  ProgressBar bar("flight", o.num_images, o.progress);
  for (int k = 0; k < o.num_images; ++k) {
    while ((target - p).norm() < o.step_m) target = Eigen::Vector2d(uni(-lim, lim), uni(-lim, lim));
    const Eigen::Vector2d dir2 = (target - p).normalized();
    p += o.step_m * dir2;
    const double s = 0.5 + 0.5 * std::sin(0.21 * k + alt_phase);
    const double t = 0.5 + 0.5 * std::sin(0.37 * k + pitch_phase);
    const Geodetic ground = area.EnuToGeodetic({p.x(), p.y(), 0});
    const Geodetic where{ground.lat_deg, ground.lon_deg,
                         o.altitude_min_m + s * (o.altitude_max_m - o.altitude_min_m)};
    YawPitchRoll ypr;
    ypr.yaw_deg =
        std::atan2(dir2.x(), dir2.y()) * 180 / M_PI + uni(-o.yaw_jitter_deg, o.yaw_jitter_deg);
    ypr.pitch_deg = o.pitch_min_deg + t * (o.pitch_max_deg - o.pitch_min_deg);
    ypr.roll_deg = uni(-o.roll_max_deg, o.roll_max_deg);
    // Degradations drawn for every image (also when resuming, so the random stream stays aligned).
    RenderOptions ro;
    ro.shade = true;
    ro.sun_in_enu = Eigen::Vector3d(uni(-1, 1), uni(-1, 1), uni(0.5, 1.5));
    const double exposure = uni(o.exposure_min, o.exposure_max), blur = uni(0, o.blur_max_px);
    const int quality = static_cast<int>(std::lround(uni(o.jpeg_min, o.jpeg_max)));
    const uint64_t noise_seed = rng();
    char id[32];
    std::snprintf(id, sizeof(id), "q%05d", k);
    QueryRow q;
    q.id = id;
    q.image = "images/" + q.id + ".jpg";
    q.camera = o.camera;
    q.ecef_from_cam = EcefFromCamPose(where, ypr);
    const std::string path = dir + "/" + q.image;
    const std::string coords_path = dir + "/coords/" + q.id + ".rcm";
    const bool need_image = !fs::exists(path),
               need_coords = o.write_coords && !fs::exists(coords_path);
    if (need_image || need_coords) {
      const RenderedView v = renderer.Render(o.camera, *q.ecef_from_cam, ro);
      if (need_coords) fs::create_directories(fs::path(dir) / "coords");
      // The coordinate map (the query's own geometry, for ground-truth correspondences) after the
      // image.
      auto write_coords = [&] {
        if (need_coords)
          CoordinateMap::FromDepth(o.camera, *q.ecef_from_cam, area.origin_ecef(), v.depth)
              .Write(coords_path);
      };
      if (!need_image) {
        write_coords();
        rows.push_back(std::move(q));
        bar.Update(1);
        continue;
      }
      cv::Mat rgb(v.height, v.width, CV_8UC3, const_cast<uint8_t*>(v.rgb.data())), img;
      cv::cvtColor(rgb, img, cv::COLOR_RGB2BGR);
      img.convertTo(img, CV_32FC3, exposure);
      if (blur > 0.2) cv::GaussianBlur(img, img, cv::Size(0, 0), blur);
      cv::Mat noise(img.size(), CV_32FC3);
      cv::theRNG().state = noise_seed;
      cv::randn(noise, 0.0, o.noise_sigma);
      img += noise;
      img.convertTo(img, CV_8UC3);
      std::vector<uint8_t> buf;
      RIM_CHECK(cv::imencode(".jpg", img, buf, {cv::IMWRITE_JPEG_QUALITY, quality}))
          << "JPEG encoding failed";
      WriteFileAtomic(path, std::string(buf.begin(), buf.end()));
      write_coords();
    }
    rows.push_back(std::move(q));
    bar.Update(1);
  }
  bar.Finish();
  WriteQueriesCsv(dir + "/queries.csv", rows);
  return rows;
}

}  // namespace rim
