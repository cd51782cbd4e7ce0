#include "data/core/image_file.h"

#include <cstring>

#include "data/core/check.h"
#include "data/core/fs.h"

namespace rim {
namespace {

uint32_t Be16(const std::string& b, size_t at) {
  return (uint32_t(uint8_t(b[at])) << 8) | uint8_t(b[at + 1]);
}
uint32_t Be32(const std::string& b, size_t at) { return (Be16(b, at) << 16) | Be16(b, at + 2); }

void CheckSize(int64_t w, int64_t h, const std::string& name) {
  RIM_CHECK(w > 0 && h > 0) << "image '" << name << "' declares a size of " << w << "x" << h;
  RIM_CHECK(w <= kMaxImageSide && h <= kMaxImageSide && w * h <= kMaxImagePixels)
      << "image '" << name << "' is " << w << "x" << h
      << ": larger than this program reads (at most " << kMaxImageSide << " pixels a side and "
      << kMaxImagePixels << " pixels); downscale it first";
}

// Walks the JPEG markers from SOI to EOI (entropy-coded data is skipped byte by byte: inside it
// 0xFF is followed by 0x00 or a restart marker). A file that ends before EOI is truncated.
ImageFileInfo ProbeJpeg(const std::string& b, const std::string& name) {
  ImageFileInfo info;
  info.format = "jpeg";
  size_t p = 2;
  bool frame = false, scan = false;
  const auto truncated = [&](const char* where) {
    RIM_FAIL() << "image '" << name << "' is truncated or corrupt: the JPEG data ends " << where
               << " (no end-of-image marker; " << b.size() << " bytes)";
  };
  while (true) {
    if (p >= b.size())
      truncated(scan ? "inside the compressed image" : "before the compressed image");
    if (uint8_t(b[p]) != 0xFF) {
      RIM_CHECK(scan) << "image '" << name << "' is corrupt: no JPEG marker at byte " << p;
      ++p;  // entropy-coded data
      continue;
    }
    if (p + 1 >= b.size()) truncated("inside the compressed image");
    const uint8_t m = uint8_t(b[p + 1]);
    if (m == 0xFF) {  // fill byte
      ++p;
      continue;
    }
    if (m == 0x00 || (m >= 0xD0 && m <= 0xD7)) {  // stuffed 0xFF, restart marker
      RIM_CHECK(scan) << "image '" << name << "' is corrupt: unexpected JPEG byte pair at " << p;
      p += 2;
      continue;
    }
    if (m == 0xD9) {  // EOI
      RIM_CHECK(frame && scan) << "image '" << name << "' is corrupt: the JPEG ends before its "
                               << (frame ? "compressed image" : "frame header");
      return info;
    }
    if (m == 0x01 || m == 0xD8) {  // TEM, a stray SOI: no length
      p += 2;
      continue;
    }
    if (p + 4 > b.size()) truncated(scan ? "inside the compressed image" : "in a header segment");
    const uint32_t len = Be16(b, p + 2);
    RIM_CHECK(len >= 2) << "image '" << name << "' is corrupt: JPEG segment of length " << len
                        << " at byte " << p;
    if (p + 2 + len > b.size())
      truncated(scan ? "inside the compressed image" : "in a header segment");
    const bool sof = m >= 0xC0 && m <= 0xCF && m != 0xC4 && m != 0xC8 && m != 0xCC;
    if (sof) {
      RIM_CHECK(len >= 8) << "image '" << name << "' is corrupt: short JPEG frame header";
      info.height = Be16(b, p + 5);
      info.width = Be16(b, p + 7);
      // Height 0 means "defined by a later DNL marker" (rare); the decoder then finds it.
      if (info.height > 0) CheckSize(info.width, info.height, name);
      frame = true;
    }
    scan = scan || m == 0xDA;  // SOS: compressed data follows the header
    p += 2 + len;
  }
}

ImageFileInfo ProbePng(const std::string& b, const std::string& name) {
  ImageFileInfo info;
  info.format = "png";
  const auto truncated = [&] {
    RIM_FAIL() << "image '" << name
               << "' is truncated or corrupt: the PNG data ends before its IEND chunk (" << b.size()
               << " bytes)";
  };
  size_t p = 8;
  bool header = false;
  while (true) {
    if (p + 12 > b.size()) truncated();
    const uint64_t len = Be32(b, p);
    const std::string type = b.substr(p + 4, 4);
    if (p + 12 + len > b.size()) truncated();
    if (type == "IHDR") {
      RIM_CHECK(len >= 8) << "image '" << name << "' is corrupt: short PNG header";
      info.width = Be32(b, p + 8);
      info.height = Be32(b, p + 12);
      CheckSize(info.width, info.height, name);
      header = true;
    } else {
      RIM_CHECK(header) << "image '" << name
                        << "' is corrupt: the PNG does not start with its IHDR chunk";
    }
    if (type == "IEND") return info;
    p += 12 + len;
  }
}

}  // namespace

ImageFileInfo ProbeImageBytes(const std::string& b, const std::string& name) {
  // OpenCV's imdecode asserts on an empty buffer with a message that names no file.
  RIM_CHECK(!b.empty()) << "image '" << name << "' is empty (0 bytes)";
  if (b.size() >= 3 && uint8_t(b[0]) == 0xFF && uint8_t(b[1]) == 0xD8 && uint8_t(b[2]) == 0xFF)
    return ProbeJpeg(b, name);
  if (b.size() >= 8 && std::memcmp(b.data(), "\x89PNG\r\n\x1a\n", 8) == 0) return ProbePng(b, name);
  return {};
}

ImageFileInfo ProbeImageFile(const std::string& path) {
  return ProbeImageBytes(ReadFileToString(path), path);
}

}  // namespace rim
