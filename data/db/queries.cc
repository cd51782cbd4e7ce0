#include "data/db/queries.h"

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <cmath>
#include <map>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <random>

#include "data/core/check.h"
#include "data/core/fs.h"
#include "data/core/progress.h"
#include "data/db/coord_map.h"
#include "data/db/csv.h"
#include "data/geo/attitude.h"
#include "data/geo/geodesy.h"

namespace rim {
namespace fs = std::filesystem;

namespace {
const std::vector<std::string> kPoseColumns = {"x_ecef", "y_ecef", "z_ecef", "qw",
                                               "qx",     "qy",     "qz"};
}

void CheckImportedQueries(const std::vector<QueryRow>& rows, const std::string& source,
                          bool check_heights) {
  std::map<std::string, size_t> ids;
  for (size_t i = 0; i < rows.size(); ++i) {
    const QueryRow& q = rows[i];
    const std::string what = source + ": query " + std::to_string(i + 1) + " (" + q.image + ")";
    const auto [first, fresh] = ids.emplace(q.id, i);
    RIM_CHECK(fresh) << what << ": id '" << q.id << "' is already the id of query "
                     << first->second + 1 << " (" << rows[first->second].image
                     << "); ids are the file names' stems and must be unique";
    CheckManifestPath(q.image, what, "image");
    if (!q.ecef_from_cam) continue;
    const Eigen::Vector3d& t = q.ecef_from_cam->translation;
    RIM_CHECK(t.allFinite()) << what << ": position is not finite";
    if (!check_heights) continue;
    const Geodetic g = EcefToGeodetic(t);
    RIM_CHECK(g.h_m >= kMinQueryHeightM && g.h_m <= kMaxQueryHeightM)
        << what << ": ellipsoidal height " << g.h_m << " m is impossible for a camera (expected "
        << kMinQueryHeightM << " to " << kMaxQueryHeightM << " m)";
  }
}

void WriteQueriesCsv(const std::string& path, const std::vector<QueryRow>& rows) {
  WriteFileAtomic(path, [&](std::ostream& out) {
    std::vector<std::string> header = {"id", "image", "width", "height", "fx", "fy", "cx", "cy"};
    header.insert(header.end(), kPoseColumns.begin(), kPoseColumns.end());
    out << CsvLine(header);
    for (const QueryRow& q : rows) {
      std::vector<std::string> f = {q.id,
                                    q.image,
                                    std::to_string(q.camera.width),
                                    std::to_string(q.camera.height),
                                    FormatDouble(q.camera.fx),
                                    FormatDouble(q.camera.fy),
                                    FormatDouble(q.camera.cx),
                                    FormatDouble(q.camera.cy)};
      if (q.ecef_from_cam) {
        const auto& t = q.ecef_from_cam->translation;
        const auto& r = q.ecef_from_cam->rotation;
        for (double v : {t.x(), t.y(), t.z(), r.w(), r.x(), r.y(), r.z()})
          f.push_back(FormatDouble(v));
      } else {
        f.insert(f.end(), 7, "");
      }
      out << CsvLine(f);
    }
  });
}

std::vector<QueryRow> ReadQueriesCsv(const std::string& path) {
  const CsvTable t = CsvTable::Read(path);
  std::vector<QueryRow> rows;
  std::map<std::string, size_t> ids;  // first row of each id
  for (size_t r = 0; r < t.rows(); ++r) {
    QueryRow q;
    q.id = t.Get(r, "id");
    q.image = t.Get(r, "image");
    RIM_CHECK(!q.id.empty() && !q.image.empty()) << t.Where(r) << ": empty id or image";
    const auto [first, fresh] = ids.emplace(q.id, r);
    RIM_CHECK(fresh) << t.Where(r) << ": query id " << q.id << " already appears in row "
                     << t.Line(first->second);
    q.image = CheckManifestPath(q.image, t.Where(r) + " (query " + q.id + ")", "image");
    q.camera.width = t.GetInt(r, "width");
    q.camera.height = t.GetInt(r, "height");
    q.camera.fx = t.GetDouble(r, "fx");
    q.camera.fy = t.GetDouble(r, "fy");
    q.camera.cx = t.GetDouble(r, "cx");
    q.camera.cy = t.GetDouble(r, "cy");
    try {
      q.camera.Check();
    } catch (const Error& e) {
      RIM_FAIL() << t.Where(r) << " (query " << q.id << "): " << e.what();
    }
    int empty = 0;
    bool has_columns = true;
    for (const auto& c : kPoseColumns) {
      if (!t.has(c)) {
        has_columns = false;
        break;
      }
      empty += t.Get(r, c).empty();
    }
    if (has_columns && empty == 0) {
      double v[7];
      for (int k = 0; k < 7; ++k) v[k] = t.GetDouble(r, kPoseColumns[k]);
      for (int k = 0; k < 7; ++k) {
        RIM_CHECK(std::isfinite(v[k]))
            << t.Where(r) << " (query " << q.id << "): ground-truth " << kPoseColumns[k] << " is "
            << v[k] << " (leave all seven pose fields empty when unknown)";
      }
      const Eigen::Quaterniond rot(v[3], v[4], v[5], v[6]);
      RIM_CHECK(std::abs(rot.norm() - 1) < 1e-6)
          << t.Where(r) << " (query " << q.id << "): quaternion norm " << rot.norm() << " is not 1";
      q.ecef_from_cam = Rigid3d(rot, Eigen::Vector3d(v[0], v[1], v[2]));
    } else if (has_columns) {
      RIM_CHECK_EQ(empty, 7) << t.Where(r) << " (query " << q.id
                             << "): ground-truth pose is partial (" << 7 - empty
                             << " of 7 fields set)";
    }
    rows.push_back(std::move(q));
  }
  return rows;
}

namespace {
std::vector<double> ReadNumbers(const std::string& path) {
  std::ifstream in(path);
  RIM_CHECK(in.good()) << "cannot open '" << path << "'";
  std::vector<double> v;
  double x;
  while (in >> x) v.push_back(x);
  return v;
}
}  // namespace

std::vector<QueryRow> ImportCrossLoc(const std::string& dir, const std::string& split,
                                     const Eigen::Vector3d& origin) {
  const fs::path base = fs::path(dir) / split;
  RIM_CHECK(fs::is_directory(base / "rgb"))
      << "CrossLoc layout: '" << (base / "rgb").string() << "' does not exist";
  std::vector<fs::path> images;
  for (const auto& e : fs::directory_iterator(base / "rgb")) {
    const std::string ext = e.path().extension().string();
    if (ext == ".png" || ext == ".jpg" || ext == ".jpeg" || ext == ".JPG" || ext == ".PNG")
      images.push_back(e.path());
  }
  std::sort(images.begin(), images.end());
  RIM_CHECK(!images.empty()) << "no images in '" << (base / "rgb").string() << "'";
  std::vector<QueryRow> rows;
  for (const fs::path& img : images) {
    const std::string stem = img.stem().string();
    QueryRow q;
    q.id = stem;
    q.image = (fs::path(split) / "rgb" / img.filename()).string();
    const cv::Mat probe = cv::imread(img.string(), cv::IMREAD_UNCHANGED);
    RIM_CHECK(!probe.empty()) << "cannot read image '" << img.string() << "'";
    const fs::path calib = base / "calibration" / (stem + ".txt");
    const std::vector<double> f = ReadNumbers(calib.string());
    RIM_CHECK(!f.empty() && f[0] > 0)
        << "'" << calib.string() << "': expected a positive focal length in pixels";
    q.camera = PinholeCamera::FromFocal(probe.cols, probe.rows, f[0]);
    const fs::path pose = base / "poses" / (stem + ".txt");
    if (fs::exists(pose)) {
      const std::vector<double> m = ReadNumbers(pose.string());
      RIM_CHECK_GE(m.size(), 12) << "'" << pose.string()
                                 << "': expected a 4x4 camera-to-world matrix";
      Eigen::Matrix4d mat = Eigen::Matrix4d::Identity();
      for (int i = 0; i < 12; ++i) mat(i / 4, i % 4) = m[i];
      RIM_CHECK(mat.allFinite()) << "'" << pose.string() << "': pose contains NaN or Inf";
      const Eigen::Matrix3d r = mat.topLeftCorner<3, 3>();
      RIM_CHECK((r.transpose() * r - Eigen::Matrix3d::Identity()).norm() < 1e-4 &&
                r.determinant() > 0)
          << "'" << pose.string() << "': rotation part is not a rotation";
      q.ecef_from_cam = Rigid3d(r, Eigen::Vector3d(mat.topRightCorner<3, 1>() + origin));
    }
    rows.push_back(std::move(q));
  }
  // Ids and paths; not the heights: a CrossLoc world frame may be local (--origin 0,0,0).
  CheckImportedQueries(rows, "'" + base.string() + "'", /*check_heights=*/false);
  WriteQueriesCsv(dir + "/queries.csv", rows);
  return rows;
}

std::vector<QueryRow> ImportDjiCsv(const std::string& csv_path,
                                   const std::optional<PinholeCamera>& fallback,
                                   double altitude_offset_m) {
  const CsvTable t = CsvTable::Read(csv_path);
  for (const char* c : {"image", "lat", "lon", "alt", "yaw", "pitch", "roll"}) {
    RIM_CHECK(t.has(c)) << "'" << csv_path << "' has no column '" << c << "' (DJI-style CSV)";
  }
  const fs::path dir = fs::path(csv_path).parent_path();
  std::vector<QueryRow> rows;
  std::map<std::string, size_t> ids;  // first row of each id
  for (size_t r = 0; r < t.rows(); ++r) {
    QueryRow q;
    q.image = CheckManifestPath(t.Get(r, "image"), t.Where(r), "image");
    q.id = fs::path(q.image).stem().string();
    const auto [first, fresh] = ids.emplace(q.id, r);
    RIM_CHECK(fresh) << t.Where(r) << " (image " << q.image << "): id '" << q.id
                     << "' (the file name's stem) is already the id of row "
                     << t.Line(first->second) << " (" << t.Get(first->second, "image") << ")";
    const double alt = t.GetDouble(r, "alt");
    const Geodetic g{t.GetDouble(r, "lat"), t.GetDouble(r, "lon"), alt + altitude_offset_m};
    const YawPitchRoll ypr{t.GetDouble(r, "yaw"), t.GetDouble(r, "pitch"), t.GetDouble(r, "roll")};
    const std::pair<const char*, double> fields[] = {
        {"lat", g.lat_deg},   {"lon", g.lon_deg},       {"alt", alt},
        {"yaw", ypr.yaw_deg}, {"pitch", ypr.pitch_deg}, {"roll", ypr.roll_deg}};
    for (const auto& [column, v] : fields) {
      RIM_CHECK(std::isfinite(v)) << t.Where(r) << " (image " << q.image << "): " << column << " '"
                                  << t.Get(r, column) << "' is not a finite number";
    }
    RIM_CHECK(std::abs(g.lat_deg) <= 90) << t.Where(r) << " (image " << q.image << "): lat "
                                         << g.lat_deg << " is outside [-90, 90] degrees";
    RIM_CHECK(std::abs(g.lon_deg) <= 180) << t.Where(r) << " (image " << q.image << "): lon "
                                          << g.lon_deg << " is outside [-180, 180] degrees";
    RIM_CHECK(g.h_m >= kMinQueryHeightM && g.h_m <= kMaxQueryHeightM)
        << t.Where(r) << " (image " << q.image << "): altitude " << g.h_m
        << " m (alt + --alt-offset) is impossible for a camera (expected " << kMinQueryHeightM
        << " to " << kMaxQueryHeightM << " m, WGS84 ellipsoidal)";
    int w = fallback ? fallback->width : 0, h = fallback ? fallback->height : 0;
    if (t.has("width") && t.has("height")) {
      w = t.GetInt(r, "width");
      h = t.GetInt(r, "height");
    } else if (w == 0) {
      const cv::Mat probe = cv::imread((dir / q.image).string(), cv::IMREAD_UNCHANGED);
      RIM_CHECK(!probe.empty()) << t.Where(r) << ": cannot read '" << (dir / q.image).string()
                                << "' for its size";
      w = probe.cols;
      h = probe.rows;
    }
    if (t.has("fx")) {
      q.camera = PinholeCamera::FromFocal(w, h, t.GetDouble(r, "fx"));
    } else if (t.has("hfov_deg")) {
      q.camera = PinholeCamera::FromHorizontalFov(w, h, t.GetDouble(r, "hfov_deg"));
    } else {
      RIM_CHECK(fallback) << "'" << csv_path
                          << "' has neither fx nor hfov_deg columns: pass intrinsics";
      q.camera = fallback->Scaled(w, h);
    }
    q.ecef_from_cam = EcefFromCamPose(g, ypr);
    rows.push_back(std::move(q));
  }
  return rows;
}

}  // namespace rim
