#include "data/photos/photos.h"

#include <GeographicLib/Geoid.hpp>

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <memory>
#include <mutex>
#include <sstream>

// exiv2 0.27's API hands out std::auto_ptr (deprecated in C++17); the warnings are about its
// types, not our use of them.
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wdeprecated-declarations"
#include <exiv2/exiv2.hpp>

#include "data/core/check.h"

namespace rim {
namespace fs = std::filesystem;

namespace {

constexpr const char* kDjiNamespace = "http://www.dji.com/drone-dji/1.0/";

void InitExiv2() {
  static std::once_flag once;
  std::call_once(once, [] {
    Exiv2::XmpParser::initialize();
    Exiv2::LogMsg::setLevel(Exiv2::LogMsg::mute);  // errors reach us as exceptions
    // Register DJI's namespace under its usual prefix, so its keys are Xmp.drone-dji.* whatever
    // prefix a file declares.
    Exiv2::XmpProperties::registerNs(kDjiNamespace, "drone-dji");
  });
}

std::string Trim(const std::string& s) {
  size_t a = 0, b = s.size();
  while (a < b && std::isspace(static_cast<unsigned char>(s[a]))) ++a;
  while (b > a && std::isspace(static_cast<unsigned char>(s[b - 1]))) --b;
  return s.substr(a, b - a);
}

// A reader of one photo's tags that names the file and the tag in every error.
class Tags {
 public:
  Tags(const std::string& file, const Exiv2::ExifData& exif, const Exiv2::XmpData& xmp)
      : file_(file), exif_(exif), xmp_(xmp) {}

  // An XMP number (DJI writes text such as "+45.30"); nullopt when the tag is absent.
  std::optional<double> Xmp(const std::string& key) const {
    const auto it = xmp_.findKey(Exiv2::XmpKey(key));
    if (it == xmp_.end()) return std::nullopt;
    const std::string text = Trim(it->toString());
    char* end = nullptr;
    const double v = std::strtod(text.c_str(), &end);
    RIM_CHECK(!text.empty() && end == text.c_str() + text.size())
        << "'" << file_ << "': " << key << " is '" << text << "', not a number";
    RIM_CHECK(std::isfinite(v)) << "'" << file_ << "': " << key << " is " << text;
    return v;
  }

  bool HasXmp(const std::string& key) const {
    return xmp_.findKey(Exiv2::XmpKey(key)) != xmp_.end();
  }

  const Exiv2::Exifdatum* Exif(const std::string& key) const {
    const auto it = exif_.findKey(Exiv2::ExifKey(key));
    return it == exif_.end() ? nullptr : &*it;
  }

  // Component `i` of a rational EXIF value.
  double Rational(const Exiv2::Exifdatum& d, long i) const {
    RIM_CHECK(d.count() > i) << "'" << file_ << "': " << d.key() << " has " << d.count()
                             << " values, expected at least " << i + 1;
    const Exiv2::Rational r = d.toRational(i);
    RIM_CHECK(r.second != 0) << "'" << file_ << "': " << d.key() << " has the rational " << r.first
                             << "/0";
    return static_cast<double>(r.first) / r.second;
  }

  std::optional<double> ExifNumber(const std::string& key) const {
    const Exiv2::Exifdatum* d = Exif(key);
    if (!d) return std::nullopt;
    const double v = Rational(*d, 0);
    RIM_CHECK(std::isfinite(v)) << "'" << file_ << "': " << key << " is " << v;
    return v;
  }

  std::optional<long> ExifInteger(const std::string& key) const {
    const Exiv2::Exifdatum* d = Exif(key);
    if (!d || d->count() == 0) return std::nullopt;
    return d->toLong(0);
  }

  // EXIF GPS latitude or longitude: degrees, minutes, seconds and the N/S or E/W reference.
  std::optional<double> ExifGpsAngle(const std::string& key, char positive, char negative,
                                     double max_deg) const {
    const Exiv2::Exifdatum* d = Exif(key);
    if (!d) return std::nullopt;
    const double deg = Rational(*d, 0);
    const double min = d->count() > 1 ? Rational(*d, 1) : 0;
    const double sec = d->count() > 2 ? Rational(*d, 2) : 0;
    RIM_CHECK(deg >= 0 && min >= 0 && min < 60 && sec >= 0 && sec < 60)
        << "'" << file_ << "': " << key << " is " << deg << " deg " << min << "' " << sec
        << "\" (degrees, minutes < 60, seconds < 60)";
    const double v = deg + min / 60 + sec / 3600;
    RIM_CHECK(v <= max_deg) << "'" << file_ << "': " << key << " is " << v << " deg, beyond "
                            << max_deg;
    const Exiv2::Exifdatum* ref = Exif(key + "Ref");
    RIM_CHECK(ref) << "'" << file_ << "': " << key << " without " << key << "Ref";
    const std::string r = Trim(ref->toString());
    const char c = r.empty() ? ' ' : static_cast<char>(std::toupper(r[0]));
    RIM_CHECK(r.size() == 1 && (c == positive || c == negative))
        << "'" << file_ << "': " << key << "Ref is '" << r << "', expected " << positive << " or "
        << negative;
    return c == negative ? -v : v;
  }

 private:
  const std::string& file_;
  const Exiv2::ExifData& exif_;
  const Exiv2::XmpData& xmp_;
};

// A complete JPEG ends with the end-of-image marker FF D9 (some writers append a little padding
// or trailing data after it); a copy cut short does not.
bool EndsWithEndOfImage(const std::string& path) {
  std::ifstream in(path, std::ios::binary | std::ios::ate);
  if (!in) return false;
  const std::streamoff size = in.tellg();
  const std::streamoff tail = std::min<std::streamoff>(size, 64 * 1024);
  std::string buf(static_cast<size_t>(tail), '\0');
  in.seekg(size - tail);
  in.read(buf.data(), tail);
  return buf.find("\xFF\xD9") != std::string::npos;
}

}  // namespace

PhotoMetadata ReadPhotoMetadata(const std::string& path) {
  InitExiv2();
  PhotoMetadata m;
  m.file = path;
  RIM_CHECK(fs::is_regular_file(path)) << "'" << path << "' is not a file";
  Exiv2::Image::AutoPtr image;
  try {
    image = Exiv2::ImageFactory::open(path);
    image->readMetadata();
  } catch (const std::exception& e) {
    RIM_FAIL() << "'" << path << "' is not a readable JPEG: " << e.what();
  }
  RIM_CHECK(image->mimeType() == "image/jpeg")
      << "'" << path << "' is not a JPEG (its content is " << image->mimeType() << ")";
  m.width = image->pixelWidth();
  m.height = image->pixelHeight();
  RIM_CHECK(m.width > 0 && m.height > 0)
      << "'" << path << "' is not a readable JPEG: no frame header with the image size";
  RIM_CHECK(EndsWithEndOfImage(path))
      << "'" << path << "' is not a complete JPEG: no end-of-image marker (a truncated copy?)";

  const Tags tags(path, image->exifData(), image->xmpData());
  try {
    // Size and orientation as the readers will see the image.
    if (const auto o = tags.ExifInteger("Exif.Image.Orientation")) {
      RIM_CHECK(*o == 1) << "'" << path << "': Exif.Image.Orientation is " << *o
                         << "; image readers rotate such a photo, so its camera would not be "
                            "the one the metadata describes (only 1, upright, is supported)";
    }
    const auto px = tags.ExifInteger("Exif.Photo.PixelXDimension");
    const auto py = tags.ExifInteger("Exif.Photo.PixelYDimension");
    RIM_CHECK(!px || *px == m.width)
        << "'" << path << "': Exif.Photo.PixelXDimension is " << *px << " but the image is "
        << m.width << " pixels wide (resized after capture? its metadata describes the original)";
    RIM_CHECK(!py || *py == m.height)
        << "'" << path << "': Exif.Photo.PixelYDimension is " << *py << " but the image is "
        << m.height << " pixels high (resized after capture? its metadata describes the original)";

    // Position: DJI's XMP first, each value falling back to EXIF GPS.
    if ((m.lat_deg = tags.Xmp("Xmp.drone-dji.GpsLatitude"))) {
      m.lat_tag = "Xmp.drone-dji.GpsLatitude";
    } else if ((m.lat_deg = tags.ExifGpsAngle("Exif.GPSInfo.GPSLatitude", 'N', 'S', 90))) {
      m.lat_tag = "Exif.GPSInfo.GPSLatitude";
    }
    for (const char* key : {"Xmp.drone-dji.GpsLongitude", "Xmp.drone-dji.GpsLongtitude"}) {
      if (!m.lon_deg && (m.lon_deg = tags.Xmp(key))) m.lon_tag = key;
    }
    if (!m.lon_deg && (m.lon_deg = tags.ExifGpsAngle("Exif.GPSInfo.GPSLongitude", 'E', 'W', 180)))
      m.lon_tag = "Exif.GPSInfo.GPSLongitude";
    if ((m.height_m = tags.Xmp("Xmp.drone-dji.AbsoluteAltitude"))) {
      m.height_tag = "Xmp.drone-dji.AbsoluteAltitude";
    } else if ((m.height_m = tags.ExifNumber("Exif.GPSInfo.GPSAltitude"))) {
      m.height_tag = "Exif.GPSInfo.GPSAltitude";
      const auto ref = tags.ExifInteger("Exif.GPSInfo.GPSAltitudeRef");
      RIM_CHECK(!ref || *ref == 0 || *ref == 1)
          << "'" << path << "': Exif.GPSInfo.GPSAltitudeRef is " << *ref
          << ", expected 0 (above sea level) or 1 (below)";
      if (ref && *ref == 1) *m.height_m = -*m.height_m;
    }
    RIM_CHECK(!m.lat_deg || std::abs(*m.lat_deg) <= 90)
        << "'" << path << "': " << m.lat_tag << " is " << *m.lat_deg << ", outside [-90, 90]";
    RIM_CHECK(!m.lon_deg || std::abs(*m.lon_deg) <= 180)
        << "'" << path << "': " << m.lon_tag << " is " << *m.lon_deg << ", outside [-180, 180]";
    RIM_CHECK(!m.height_m || (*m.height_m > -1000 && *m.height_m < 20000))
        << "'" << path << "': " << m.height_tag << " is " << *m.height_m
        << " m, outside (-1000, 20000)";

    // The camera's attitude: the gimbal's angles, never the aircraft's Flight*Degree.
    const auto yaw = tags.Xmp("Xmp.drone-dji.GimbalYawDegree");
    const auto pitch = tags.Xmp("Xmp.drone-dji.GimbalPitchDegree");
    const auto roll = tags.Xmp("Xmp.drone-dji.GimbalRollDegree");
    RIM_CHECK(!yaw || std::abs(*yaw) <= 360)
        << "'" << path << "': Xmp.drone-dji.GimbalYawDegree is " << *yaw << ", outside [-360, 360]";
    RIM_CHECK(!pitch || std::abs(*pitch) <= 90)
        << "'" << path << "': Xmp.drone-dji.GimbalPitchDegree is " << *pitch
        << ", outside [-90, 90] (-90 looks straight down)";
    RIM_CHECK(!roll || std::abs(*roll) <= 180)
        << "'" << path << "': Xmp.drone-dji.GimbalRollDegree is " << *roll
        << ", outside [-180, 180]";
    if (yaw && pitch && roll) m.gimbal = YawPitchRoll{*yaw, *pitch, *roll};

    // Why there is no pose, tag by tag.
    std::vector<std::string> why;
    if (!m.lat_deg) why.push_back("no Xmp.drone-dji.GpsLatitude or Exif.GPSInfo.GPSLatitude");
    if (!m.lon_deg) why.push_back("no Xmp.drone-dji.GpsLongitude or Exif.GPSInfo.GPSLongitude");
    if (!m.height_m) why.push_back("no Xmp.drone-dji.AbsoluteAltitude or Exif.GPSInfo.GPSAltitude");
    if (m.lat_deg && m.lon_deg && *m.lat_deg == 0 && *m.lon_deg == 0)
      why.push_back(m.lat_tag + " and " + m.lon_tag + " are 0, 0 (no GPS fix)");
    if (!yaw) why.push_back("no Xmp.drone-dji.GimbalYawDegree");
    if (!pitch) why.push_back("no Xmp.drone-dji.GimbalPitchDegree");
    if (!roll) why.push_back("no Xmp.drone-dji.GimbalRollDegree");
    if (!m.gimbal && tags.HasXmp("Xmp.drone-dji.FlightYawDegree"))
      why.back() += " (Flight*Degree is the aircraft's attitude, not the camera's)";
    for (size_t i = 0; i < why.size(); ++i) m.unposed_reason += (i ? "; " : "") + why[i];

    // Intrinsics.
    if (const auto f = tags.Xmp("Xmp.drone-dji.CalibratedFocalLength")) {
      RIM_CHECK(*f > 0) << "'" << path << "': Xmp.drone-dji.CalibratedFocalLength is " << *f
                        << ", expected a positive number of pixels";
      PinholeCamera c = PinholeCamera::FromFocal(m.width, m.height, *f);
      const auto cx = tags.Xmp("Xmp.drone-dji.CalibratedOpticalCenterX");
      const auto cy = tags.Xmp("Xmp.drone-dji.CalibratedOpticalCenterY");
      RIM_CHECK(!cx || (*cx >= 0 && *cx <= m.width))
          << "'" << path << "': Xmp.drone-dji.CalibratedOpticalCenterX is " << *cx
          << ", outside the image's [0, " << m.width << "]";
      RIM_CHECK(!cy || (*cy >= 0 && *cy <= m.height))
          << "'" << path << "': Xmp.drone-dji.CalibratedOpticalCenterY is " << *cy
          << ", outside the image's [0, " << m.height << "]";
      if (cx) c.cx = *cx;
      if (cy) c.cy = *cy;
      m.camera = c;
      m.camera_tag = "Xmp.drone-dji.CalibratedFocalLength";
    } else {
      const auto f_mm = tags.ExifNumber("Exif.Photo.FocalLength");
      const auto xres = tags.ExifNumber("Exif.Photo.FocalPlaneXResolution");
      const auto f35 = tags.ExifInteger("Exif.Photo.FocalLengthIn35mmFilm");
      if (f_mm && *f_mm > 0 && xres) {
        const long unit = tags.ExifInteger("Exif.Photo.FocalPlaneResolutionUnit").value_or(2);
        const std::map<long, double> mm_per_unit = {{2, 25.4}, {3, 10}, {4, 1}, {5, 1e-3}};
        const auto u = mm_per_unit.find(unit);
        RIM_CHECK(u != mm_per_unit.end())
            << "'" << path << "': Exif.Photo.FocalPlaneResolutionUnit is " << unit
            << ", expected 2 (inch), 3 (cm), 4 (mm) or 5 (um)";
        RIM_CHECK(*xres > 0) << "'" << path << "': Exif.Photo.FocalPlaneXResolution is " << *xres;
        m.camera = PinholeCamera::FromFocal(m.width, m.height, *f_mm * *xres / u->second);
        m.camera_tag = "Exif.Photo.FocalLength";
      } else if (f35 && *f35 > 0) {  // 0 means unknown
        // The 35 mm equivalent: 36 mm across the long side of the image.
        m.camera = PinholeCamera::FromFocalMm(m.width, m.height, static_cast<double>(*f35),
                                              36.0 * m.width / std::max(m.width, m.height));
        m.camera_tag = "Exif.Photo.FocalLengthIn35mmFilm";
      } else {
        RIM_CHECK(!f_mm || *f_mm > 0)
            << "'" << path << "': Exif.Photo.FocalLength is " << *f_mm << " mm";
        m.intrinsics_missing =
            "no Xmp.drone-dji.CalibratedFocalLength, no Exif.Photo.FocalLength with "
            "Exif.Photo.FocalPlaneXResolution, no Exif.Photo.FocalLengthIn35mmFilm";
      }
    }
  } catch (const Error&) {
    throw;
  } catch (const std::exception& e) {  // exiv2 converting a value
    RIM_FAIL() << "'" << path << "': unreadable metadata: " << e.what();
  }
  return m;
}

PhotoImport ImportPhotos(const std::string& photos_dir, const std::string& queries_csv,
                         const PhotoImportOptions& o) {
  RIM_CHECK(fs::is_directory(photos_dir)) << "photo folder '" << photos_dir << "' does not exist";
  RIM_CHECK(!(o.fallback_focal_px && o.fallback_hfov_deg))
      << "a fallback focal length and field of view both set the focal length; give one";
  RIM_CHECK(std::isfinite(o.vertical_offset_m)) << "the vertical offset is " << o.vertical_offset_m;
  std::unique_ptr<GeographicLib::Geoid> geoid;
  if (!o.geoid_file.empty()) {
    const fs::path g(o.geoid_file);
    RIM_CHECK(fs::is_regular_file(g))
        << "geoid file '" << o.geoid_file
        << "' does not exist (a GeographicLib geoid grid such as egm96-5.pgm; see docs/photos.md)";
    RIM_CHECK(g.extension() == ".pgm")
        << "geoid file '" << o.geoid_file << "' is not a GeographicLib .pgm geoid grid";
    try {
      geoid = std::make_unique<GeographicLib::Geoid>(
          g.stem().string(), g.has_parent_path() ? g.parent_path().string() : std::string("."));
    } catch (const std::exception& e) {
      RIM_FAIL() << "geoid file '" << o.geoid_file
                 << "' is not a readable geoid grid: " << e.what();
    }
  }

  const fs::path base = fs::absolute(fs::path(queries_csv)).parent_path().lexically_normal();
  std::vector<fs::path> files;
  for (auto it = fs::recursive_directory_iterator(photos_dir);
       it != fs::recursive_directory_iterator(); ++it) {
    const std::string name = it->path().filename().string();
    if (!name.empty() && name[0] == '.') {  // hidden files and folders
      if (it->is_directory()) it.disable_recursion_pending();
      continue;
    }
    std::string ext = it->path().extension().string();
    std::transform(ext.begin(), ext.end(), ext.begin(),
                   [](unsigned char ch) { return static_cast<char>(std::tolower(ch)); });
    if (it->is_regular_file() && (ext == ".jpg" || ext == ".jpeg")) files.push_back(it->path());
  }
  std::sort(files.begin(), files.end());
  RIM_CHECK(!files.empty()) << "no JPEG photos (.jpg, .jpeg) under '" << photos_dir << "'";

  PhotoImport out;
  std::map<std::string, std::string> seen;  // id -> file
  for (const fs::path& file : files) {
    const std::string f = file.string();
    QueryRow q;
    q.id = file.stem().string();
    const auto [first, fresh] = seen.emplace(q.id, f);
    RIM_CHECK(fresh) << "'" << f << "' and '" << first->second << "' have the same name " << q.id
                     << " (query ids are file names; rename one)";
    const fs::path rel = fs::absolute(file).lexically_normal().lexically_relative(base);
    RIM_CHECK(!rel.empty() && *rel.begin() != "..")
        << "'" << f << "' is outside '" << base.string()
        << "', the folder of the queries.csv to write (its image paths are relative to it): "
           "write it inside the photo folder, e.g. --out "
        << (fs::path(photos_dir) / "queries.csv").string();
    q.image = rel.generic_string();

    const PhotoMetadata m = ReadPhotoMetadata(f);
    if (m.camera) {
      q.camera = *m.camera;
    } else if (o.fallback_focal_px) {
      q.camera = PinholeCamera::FromFocal(m.width, m.height, *o.fallback_focal_px);
    } else if (o.fallback_hfov_deg) {
      q.camera = PinholeCamera::FromHorizontalFov(m.width, m.height, *o.fallback_hfov_deg);
    } else {
      RIM_FAIL() << "'" << f << "': no intrinsics (" << m.intrinsics_missing
                 << "); pass --focal or --hfov for such photos";
    }
    q.camera.Check();

    if (m.unposed_reason.empty()) {
      double h = *m.height_m + o.vertical_offset_m;
      if (geoid) h += (*geoid)(*m.lat_deg, *m.lon_deg);
      q.ecef_from_cam = EcefFromCamPose({*m.lat_deg, *m.lon_deg, h}, *m.gimbal);
      (m.lat_tag.rfind("Xmp.", 0) == 0 ? out.position_from_xmp : out.position_from_exif)++;
    } else {
      RIM_CHECK(!o.require_pose) << "'" << f << "' has no pose: " << m.unposed_reason
                                 << " (--require-pose)";
      out.unposed.push_back(f + ": " + m.unposed_reason);
    }
    out.rows.push_back(std::move(q));
  }
  return out;
}

}  // namespace rim

#pragma GCC diagnostic pop
