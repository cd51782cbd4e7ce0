#include "data/db/coord_map.h"

#include <zlib.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <fstream>
#include <limits>

#include "data/core/check.h"
#include "data/core/fs.h"

namespace rim {
namespace {

constexpr char kMagic[8] = {'R', 'I', 'M', 'C', 'M', 'A', 'P', '1'};
constexpr uint32_t kMaxQ = (1u << 24) - 1;
constexpr size_t kHeaderBytes = 8 + 2 * 4 + 4 * 8 + 7 * 8 + 3 * 8 + 2 * 8 + 8 + 8;
constexpr uint32_t kMaxSide = 16384;  // pixels per side a header may announce
constexpr double kMaxDepthStep =
    1.0;  // metres; rendering uses 1 mm (coarsened only for huge ranges)
constexpr uint64_t kMaxDeflateRatio = 1032;

template <typename T>
void Put(std::string* s, T v) {
  s->append(reinterpret_cast<const char*>(&v), sizeof(T));
}

template <typename T>
T Get(const std::string& s, size_t* pos) {
  T v;
  std::memcpy(&v, s.data() + *pos, sizeof(T));
  *pos += sizeof(T);
  return v;
}

}  // namespace

CoordinateMap CoordinateMap::FromDepth(const PinholeCamera& camera, const Rigid3d& ecef_from_cam,
                                       const Eigen::Vector3d& origin_ecef,
                                       const std::vector<float>& depth, double depth_step_m) {
  camera.Check();
  RIM_CHECK(depth.size() == static_cast<size_t>(camera.width) * camera.height)
      << "depth buffer has " << depth.size() << " values for a " << camera.width << "x"
      << camera.height << " camera";
  RIM_CHECK_GT(depth_step_m, 0) << "depth step must be positive";
  CoordinateMap m;
  m.camera_ = camera;
  m.ecef_from_cam_ = ecef_from_cam;
  m.origin_ecef_ = origin_ecef;
  double lo = std::numeric_limits<double>::infinity(), hi = -lo;
  for (float d : depth) {
    if (std::isfinite(d)) {
      lo = std::min(lo, static_cast<double>(d));
      hi = std::max(hi, static_cast<double>(d));
    }
  }
  m.depth_min_ = std::isfinite(lo) ? lo : 0.0;
  // Coarsen the step only if the depth range would not fit in 24 bits.
  m.depth_step_ =
      std::isfinite(lo) ? std::max(depth_step_m, (hi - lo) / (kMaxQ - 2)) : depth_step_m;
  m.q_.resize(depth.size());
  for (size_t i = 0; i < depth.size(); ++i) {
    if (!std::isfinite(depth[i])) {
      m.q_[i] = 0;
      continue;
    }
    m.q_[i] = 1 + static_cast<uint32_t>(std::llround((depth[i] - m.depth_min_) / m.depth_step_));
    ++m.num_valid_;
  }
  return m;
}

double CoordinateMap::Depth(int col, int row) const {
  const uint32_t q = q_[Index(col, row)];
  if (q == 0) return std::numeric_limits<double>::quiet_NaN();
  return depth_min_ + (q - 1) * depth_step_;
}

std::optional<Eigen::Vector3d> CoordinateMap::PointAtPixel(int col, int row) const {
  if (col < 0 || row < 0 || col >= camera_.width || row >= camera_.height) return std::nullopt;
  const uint32_t q = q_[Index(col, row)];
  if (q == 0) return std::nullopt;
  const double d = depth_min_ + (q - 1) * depth_step_;
  const Eigen::Vector3d x = ecef_from_cam_ * (d * camera_.PixelRay(col, row));
  return Eigen::Vector3d(x - origin_ecef_);
}

std::optional<Eigen::Vector3d> CoordinateMap::Sample(double u, double v) const {
  if (!(u >= 0 && v >= 0 && u <= camera_.width && v <= camera_.height)) return std::nullopt;
  const double x = u - 0.5, y = v - 0.5;
  const int x0 = static_cast<int>(std::floor(x)), y0 = static_cast<int>(std::floor(y));
  const double ax = x - x0, ay = y - y0;
  std::optional<Eigen::Vector3d> p[4] = {PointAtPixel(x0, y0), PointAtPixel(x0 + 1, y0),
                                         PointAtPixel(x0, y0 + 1), PointAtPixel(x0 + 1, y0 + 1)};
  if (p[0] && p[1] && p[2] && p[3]) {
    return Eigen::Vector3d((1 - ay) * ((1 - ax) * *p[0] + ax * *p[1]) +
                           ay * ((1 - ax) * *p[2] + ax * *p[3]));
  }
  const double dist[4] = {ax * ax + ay * ay, (1 - ax) * (1 - ax) + ay * ay,
                          ax * ax + (1 - ay) * (1 - ay), (1 - ax) * (1 - ax) + (1 - ay) * (1 - ay)};
  int best = -1;
  for (int k = 0; k < 4; ++k) {
    if (p[k] && (best < 0 || dist[k] < dist[best])) best = k;
  }
  if (best < 0) return std::nullopt;
  return p[best];
}

std::string CoordinateMap::Encode() const {
  const int w = camera_.width, h = camera_.height;
  const size_t n = static_cast<size_t>(w) * h;
  std::string planes(3 * n, '\0');
  for (int r = 0; r < h; ++r) {
    uint32_t left = 0;
    for (int c = 0; c < w; ++c) {
      const size_t i = static_cast<size_t>(r) * w + c;
      const uint32_t d = (q_[i] - left) & kMaxQ;
      left = q_[i];
      planes[i] = static_cast<char>(d >> 16);
      planes[n + i] = static_cast<char>((d >> 8) & 0xFF);
      planes[2 * n + i] = static_cast<char>(d & 0xFF);
    }
  }
  uLongf packed_size = compressBound(planes.size());
  std::string packed(packed_size, '\0');
  RIM_CHECK(compress2(reinterpret_cast<Bytef*>(&packed[0]), &packed_size,
                      reinterpret_cast<const Bytef*>(planes.data()), planes.size(), 6) == Z_OK)
      << "zlib compression of a coordinate map failed";
  packed.resize(packed_size);
  std::string out(kMagic, 8);
  Put<uint32_t>(&out, w);
  Put<uint32_t>(&out, h);
  for (double v : {camera_.fx, camera_.fy, camera_.cx, camera_.cy}) Put(&out, v);
  const Eigen::Quaterniond& q = ecef_from_cam_.rotation;
  for (double v : {q.w(), q.x(), q.y(), q.z()}) Put(&out, v);
  for (int k = 0; k < 3; ++k) Put(&out, ecef_from_cam_.translation[k]);
  for (int k = 0; k < 3; ++k) Put(&out, origin_ecef_[k]);
  Put(&out, depth_min_);
  Put(&out, depth_step_);
  Put<int64_t>(&out, num_valid_);
  Put<uint64_t>(&out, packed.size());
  out += packed;
  return out;
}

void CoordinateMap::Write(const std::string& path) const { WriteFileAtomic(path, Encode()); }

CoordinateMap CoordinateMap::Parse(const std::string& s, uint64_t file_size,
                                   const std::string& path, bool header_only) {
  RIM_CHECK(s.size() >= kHeaderBytes && std::memcmp(s.data(), kMagic, 8) == 0)
      << "'" << path << "' is not a RIM coordinate map (bad magic or truncated header)";
  size_t pos = 8;
  CoordinateMap m;
  // Every header value is range-checked before anything is allocated from it.
  const uint32_t width = Get<uint32_t>(s, &pos), height = Get<uint32_t>(s, &pos);
  RIM_CHECK(width >= 1 && width <= kMaxSide && height >= 1 && height <= kMaxSide)
      << "'" << path << "': header size " << width << "x" << height << " is out of range (1.."
      << kMaxSide << " pixels per side)";
  m.camera_.width = static_cast<int>(width);
  m.camera_.height = static_cast<int>(height);
  m.camera_.fx = Get<double>(s, &pos);
  m.camera_.fy = Get<double>(s, &pos);
  m.camera_.cx = Get<double>(s, &pos);
  m.camera_.cy = Get<double>(s, &pos);
  double qv[4], t[3];
  for (double& v : qv) v = Get<double>(s, &pos);
  for (double& v : t) v = Get<double>(s, &pos);
  for (int k = 0; k < 3; ++k) m.origin_ecef_[k] = Get<double>(s, &pos);
  m.depth_min_ = Get<double>(s, &pos);
  m.depth_step_ = Get<double>(s, &pos);
  m.num_valid_ = Get<int64_t>(s, &pos);
  const uint64_t packed = Get<uint64_t>(s, &pos);
  try {
    m.camera_.Check();
  } catch (const Error& e) {
    RIM_FAIL() << "'" << path << "': bad camera in header: " << e.what();
  }
  const Eigen::Quaterniond q(qv[0], qv[1], qv[2], qv[3]);
  RIM_CHECK(q.coeffs().allFinite() && std::abs(q.norm() - 1.0) <= 1e-6)
      << "'" << path << "': header rotation is not a unit quaternion (" << qv[0] << ", " << qv[1]
      << ", " << qv[2] << ", " << qv[3] << "; norm " << q.norm() << ")";
  RIM_CHECK(std::isfinite(t[0]) && std::isfinite(t[1]) && std::isfinite(t[2]))
      << "'" << path << "': header camera position is not finite (" << t[0] << ", " << t[1] << ", "
      << t[2] << ")";
  RIM_CHECK(m.origin_ecef_.allFinite()) << "'" << path << "': header area origin is not finite ("
                                        << m.origin_ecef_.transpose() << ")";
  // Plausible magnitudes, so that every point the map gives is finite (found by
  // fuzz/coord_map_fuzzer.cc: a finite but huge position, depth or a tiny focal length overflowed
  // to infinity).
  constexpr double kMaxCoordinate = 1e9, kMaxDepth = 1e8, kMinFocal = 1e-3, kMaxIntrinsic = 1e8;
  RIM_CHECK(std::abs(t[0]) <= kMaxCoordinate && std::abs(t[1]) <= kMaxCoordinate &&
            std::abs(t[2]) <= kMaxCoordinate &&
            m.origin_ecef_.cwiseAbs().maxCoeff() <= kMaxCoordinate)
      << "'" << path << "': header camera position (" << t[0] << ", " << t[1] << ", " << t[2]
      << ") or area origin (" << m.origin_ecef_.transpose() << ") is farther than "
      << kMaxCoordinate << " m from the Earth's centre";
  RIM_CHECK(m.camera_.fx >= kMinFocal && m.camera_.fy >= kMinFocal &&
            m.camera_.fx <= kMaxIntrinsic && m.camera_.fy <= kMaxIntrinsic &&
            std::abs(m.camera_.cx) <= kMaxIntrinsic && std::abs(m.camera_.cy) <= kMaxIntrinsic)
      << "'" << path << "': bad camera in header: intrinsics fx=" << m.camera_.fx
      << " fy=" << m.camera_.fy << " cx=" << m.camera_.cx << " cy=" << m.camera_.cy
      << " are out of range";
  m.ecef_from_cam_ = Rigid3d(q, Eigen::Vector3d(t[0], t[1], t[2]));
  RIM_CHECK(std::isfinite(m.depth_min_))
      << "'" << path << "': header depth_min " << m.depth_min_ << " is not finite";
  RIM_CHECK(std::abs(m.depth_min_) <= kMaxDepth)
      << "'" << path << "': header depth_min " << m.depth_min_ << " m is out of range (at most "
      << kMaxDepth << " m)";
  RIM_CHECK(std::isfinite(m.depth_step_) && m.depth_step_ > 0 && m.depth_step_ <= kMaxDepthStep)
      << "'" << path << "': header depth step " << m.depth_step_ << " m is out of range (0, "
      << kMaxDepthStep << " m]";
  const int64_t pixels = static_cast<int64_t>(width) * height;
  RIM_CHECK(m.num_valid_ >= 0 && m.num_valid_ <= pixels)
      << "'" << path << "': header says " << m.num_valid_ << " valid pixels for a " << width << "x"
      << height << " map";
  RIM_CHECK(packed <= file_size - pos && file_size == pos + packed)
      << "'" << path << "' is truncated or has trailing bytes: " << file_size
      << " bytes, header announces " << packed << " payload bytes after the " << pos
      << "-byte header";
  // deflate never compresses more than ~1032:1: a size that this payload cannot hold is refused
  // before its planes are allocated.
  RIM_CHECK(static_cast<uint64_t>(3 * pixels) <= kMaxDeflateRatio * packed + 1024)
      << "'" << path << "': a " << packed << "-byte payload cannot hold a " << width << "x"
      << height << " map (header size inconsistent with the file size)";
  if (header_only) return m;
  const size_t n = static_cast<size_t>(m.camera_.width) * m.camera_.height;
  std::string planes(3 * n, '\0');
  uLongf size = planes.size();
  RIM_CHECK(uncompress(reinterpret_cast<Bytef*>(&planes[0]), &size,
                       reinterpret_cast<const Bytef*>(s.data() + pos), packed) == Z_OK &&
            size == planes.size())
      << "'" << path << "': corrupt coordinate payload";
  m.q_.resize(n);
  int64_t valid = 0;
  for (int r = 0; r < m.camera_.height; ++r) {
    uint32_t left = 0;
    for (int c = 0; c < m.camera_.width; ++c) {
      const size_t i = static_cast<size_t>(r) * m.camera_.width + c;
      const uint32_t d = (static_cast<uint8_t>(planes[i]) << 16) |
                         (static_cast<uint8_t>(planes[n + i]) << 8) |
                         static_cast<uint8_t>(planes[2 * n + i]);
      left = (left + d) & kMaxQ;
      m.q_[i] = left;
      valid += left != 0;
    }
  }
  RIM_CHECK_EQ(valid, m.num_valid_)
      << "'" << path << "': " << valid << " valid pixels, header says " << m.num_valid_;
  return m;
}

CoordinateMap CoordinateMap::Read(const std::string& path) {
  const std::string s = ReadFileToString(path);
  return Parse(s, s.size(), path, false);
}

CoordinateMap CoordinateMap::Decode(const std::string& bytes, const std::string& name) {
  return Parse(bytes, bytes.size(), name, false);
}

CoordinateMap CoordinateMap::ReadHeader(const std::string& path) {
  // Only the header is read; the payload size it announces is checked against the file size.
  std::ifstream in(path, std::ios::binary);
  RIM_CHECK(in.good()) << "cannot open '" << path << "'";
  std::string head(kHeaderBytes, '\0');
  in.read(&head[0], static_cast<std::streamsize>(head.size()));
  head.resize(static_cast<size_t>(in.gcount()));
  return Parse(head, FileSize(path), path, true);
}

}  // namespace rim
