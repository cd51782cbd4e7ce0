// A look at an image file before it is decoded (issue 17): a truncated JPEG decoded with only
// libjpeg's unnamed "Premature end of JPEG file" warning, and a 20000 x 20000 JPEG tried to
// allocate 4.8 GB. ProbeImageFile reads the header and the structure of JPEG and PNG files
// without decoding pixels: their size (refused above kMaxImageSide / kMaxImagePixels before any
// allocation) and whether the file is complete (a JPEG's markers up to the end-of-image marker,
// a PNG's chunks up to IEND). Other formats are left to the decoder.
#pragma once

#include <cstdint>
#include <string>

namespace rim {

constexpr int64_t kMaxImageSide = 16384;
constexpr int64_t kMaxImagePixels = int64_t(1) << 27;  // 134 M pixels (~400 MB as 8-bit RGB)

struct ImageFileInfo {
  std::string format;  // "jpeg", "png" or "" (not probed)
  int64_t width = 0, height = 0;
};

// Throws rim::Error naming the file and what is wrong: an empty (0-byte) file, a truncated or
// corrupt JPEG/PNG structure, a size of 0 or above the bounds. A file of another format gives
// format "".
ImageFileInfo ProbeImageFile(const std::string& path);
// The same on bytes already read (`name` for the messages).
ImageFileInfo ProbeImageBytes(const std::string& bytes, const std::string& name);

}  // namespace rim
