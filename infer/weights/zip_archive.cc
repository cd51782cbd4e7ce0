#include "infer/weights/zip_archive.h"

#include <algorithm>

#include "data/core/check.h"

namespace rim::weights {
namespace {

constexpr uint32_t kLocalHeader = 0x04034b50;
constexpr uint32_t kCentralHeader = 0x02014b50;
constexpr uint32_t kEndOfCentralDir = 0x06054b50;
constexpr uint32_t kZip64EndOfCentralDir = 0x06064b50;
constexpr uint32_t kZip64Locator = 0x07064b50;
constexpr size_t kEocdSize = 22;
constexpr size_t kMaxComment = 0xffff;

// Little-endian reads at an offset already checked by the caller (Need()).
uint64_t Le(std::string_view b, uint64_t at, int n) {
  uint64_t v = 0;
  for (int i = n - 1; i >= 0; --i) v = (v << 8) | uint8_t(b[size_t(at) + i]);
  return v;
}

class Reader {
 public:
  Reader(std::string_view b, const std::string& what) : b_(b), what_(what) {}
  void Need(uint64_t at, uint64_t n, const char* part) const {
    RIM_CHECK(at <= b_.size() && n <= b_.size() - at)
        << what_ << ": corrupt zip archive: " << part << " at offset " << at << " (+" << n
        << " bytes) lies outside the file of " << b_.size() << " bytes";
  }
  uint64_t U16(uint64_t at) const { return Le(b_, at, 2); }
  uint64_t U32(uint64_t at) const { return Le(b_, at, 4); }
  uint64_t U64(uint64_t at) const { return Le(b_, at, 8); }

 private:
  std::string_view b_;
  const std::string& what_;
};

}  // namespace

StoredZip::StoredZip(std::string_view b, std::string what) : what_(std::move(what)) {
  Reader r(b, what_);
  RIM_CHECK_GE(b.size(), kEocdSize)
      << what_ << ": too short for a zip archive (" << b.size() << " bytes)";
  // The end-of-central-directory record: the last signature whose comment reaches the file end.
  uint64_t eocd = UINT64_MAX;
  const uint64_t lowest =
      b.size() > kEocdSize + kMaxComment ? b.size() - kEocdSize - kMaxComment : 0;
  for (uint64_t at = b.size() - kEocdSize + 1; at-- > lowest;) {
    if (r.U32(at) == kEndOfCentralDir && at + kEocdSize + r.U16(at + 20) == b.size()) {
      eocd = at;
      break;
    }
  }
  RIM_CHECK_NE(eocd, UINT64_MAX) << what_
                                 << ": not a zip archive (no end-of-central-directory record)";
  uint64_t count = r.U16(eocd + 10);
  uint64_t cd_size = r.U32(eocd + 12);
  uint64_t cd_offset = r.U32(eocd + 16);
  if (count == 0xffff || cd_size == 0xffffffff || cd_offset == 0xffffffff) {
    RIM_CHECK(eocd >= 20 && r.U32(eocd - 20) == kZip64Locator)
        << what_ << ": corrupt zip archive: ZIP64 locator missing";
    const uint64_t z64 = r.U64(eocd - 20 + 8);
    r.Need(z64, 56, "ZIP64 end of central directory");
    RIM_CHECK(r.U32(z64) == kZip64EndOfCentralDir)
        << what_ << ": corrupt zip archive: bad ZIP64 end-of-central-directory signature";
    count = r.U64(z64 + 32);
    cd_size = r.U64(z64 + 40);
    cd_offset = r.U64(z64 + 48);
  }
  r.Need(cd_offset, cd_size, "central directory");
  // Each central header takes at least 46 bytes: the count cannot exceed what the directory holds.
  RIM_CHECK(count <= cd_size / 46)
      << what_ << ": corrupt zip archive: " << count
      << " entries cannot fit a central directory of " << cd_size << " bytes";
  entries_.reserve(size_t(count));
  uint64_t at = cd_offset;
  const uint64_t cd_end = cd_offset + cd_size;
  for (uint64_t i = 0; i < count; ++i) {
    RIM_CHECK(at <= cd_end && cd_end - at >= 46 && r.U32(at) == kCentralHeader)
        << what_ << ": corrupt zip archive: central directory entry " << i << " is malformed";
    const uint64_t flags = r.U16(at + 8);
    const uint64_t method = r.U16(at + 10);
    uint64_t csize = r.U32(at + 20);
    uint64_t usize = r.U32(at + 24);
    const uint64_t name_len = r.U16(at + 28);
    const uint64_t extra_len = r.U16(at + 30);
    const uint64_t comment_len = r.U16(at + 32);
    uint64_t local = r.U32(at + 42);
    const uint64_t var_len = name_len + extra_len + comment_len;
    RIM_CHECK(cd_end - at - 46 >= var_len)
        << what_ << ": corrupt zip archive: central directory entry " << i << " overruns it";
    Entry e;
    e.name.assign(b.data() + at + 46, size_t(name_len));
    // ZIP64 extended information: 8-byte values for each field saturated at 0xffffffff, in order.
    for (uint64_t x = at + 46 + name_len, xend = x + extra_len; xend - x >= 4;) {
      const uint64_t id = r.U16(x), len = r.U16(x + 2);
      RIM_CHECK(len <= xend - x - 4)
          << what_ << ": corrupt zip archive: extra field of '" << e.name << "' overruns its entry";
      if (id == 0x0001) {
        uint64_t p = x + 4;
        const uint64_t pend = p + len;
        auto take = [&](uint64_t& field) {
          if (field != 0xffffffff) return;
          RIM_CHECK(pend - p >= 8)
              << what_ << ": corrupt zip archive: short ZIP64 field in '" << e.name << "'";
          field = r.U64(p);
          p += 8;
        };
        take(usize);
        take(csize);
        take(local);
      }
      x += 4 + len;
    }
    RIM_CHECK((flags & 0x1) == 0) << what_ << ": entry '" << e.name << "' is encrypted";
    RIM_CHECK(method == 0 && csize == usize)
        << what_ << ": entry '" << e.name << "' is compressed (method " << method
        << "); torch.save writes stored entries only";
    r.Need(local, 30, "local file header");
    RIM_CHECK(r.U32(local) == kLocalHeader)
        << what_ << ": corrupt zip archive: bad local header signature for '" << e.name << "'";
    const uint64_t data = local + 30 + r.U16(local + 26) + r.U16(local + 28);
    r.Need(data, csize, "entry data");
    e.data = b.substr(size_t(data), size_t(csize));
    RIM_CHECK(index_.emplace(e.name, entries_.size()).second)
        << what_ << ": corrupt zip archive: entry '" << e.name << "' appears twice";
    entries_.push_back(std::move(e));
    at += 46 + var_len;
  }
}

const StoredZip::Entry* StoredZip::Find(std::string_view name) const {
  auto it = index_.find(std::string(name));
  return it == index_.end() ? nullptr : &entries_[it->second];
}

}  // namespace rim::weights
