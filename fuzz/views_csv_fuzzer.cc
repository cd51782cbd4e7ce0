// Fuzz target over the views.csv reader (ReadViewsCsv, data/db/database.h, issue 17): any bytes
// are either refused with a rim::Error or give rows that satisfy what the reader promises
// (finite pose, unit quaternion, valid camera, relative paths inside the folder, unique ids).
// Any other exception, crash or sanitizer report is a finding. Built as coord_map_fuzzer.cc is.
#include <unistd.h>

#include <cmath>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <set>
#include <string>
#include <vector>

#include "data/core/check.h"
#include "data/core/fs.h"
#include "data/db/database.h"

namespace {

// The reader takes a path: one scratch file per process.
const std::string& ScratchPath() {
  static const std::string path = "/tmp/rim-views-fuzz-" + std::to_string(::getpid()) + ".csv";
  return path;
}

// A manifest path that is empty, absolute or climbs out of its folder. A name that merely begins
// with two dots ("..coords/x.rcm") stays inside: only a ".." component leaves.
bool LeavesFolder(const std::string& path) {
  if (path.empty() || path[0] == '/') return true;
  for (const auto& part : std::filesystem::path(path).lexically_normal()) {
    if (part == "..") return true;
  }
  return false;
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string bytes(reinterpret_cast<const char*>(data), size);
  {
    std::ofstream out(ScratchPath(),
                      std::ios::binary | std::ios::trunc);  // no fsync: thousands a second
    out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
  }
  try {
    const std::vector<rim::ViewRow> rows = rim::ReadViewsCsv(ScratchPath());
    std::set<std::string> ids;
    for (const rim::ViewRow& r : rows) {
      if (!ids.insert(r.id).second) __builtin_trap();  // duplicates are refused
      if (LeavesFolder(r.image) || LeavesFolder(r.coords)) __builtin_trap();
      if (!r.ecef_from_cam.translation.allFinite()) __builtin_trap();
      if (std::abs(r.ecef_from_cam.rotation.norm() - 1.0) > 1e-5) __builtin_trap();
      if (r.camera.width <= 0 || r.camera.height <= 0 || !(r.camera.fx > 0)) __builtin_trap();
    }
  } catch (const rim::Error&) {
  }
  return 0;
}

std::vector<std::string> RimFuzzSeeds() {
  const std::string path = ScratchPath() + ".seed";
  std::vector<rim::ViewRow> rows(3);
  const rim::EnuFrame area(rim::Geodetic{46.5, 6.6, 400});
  for (int k = 0; k < 3; ++k) {
    rim::ViewRow& r = rows[k];
    r.index = k;
    r.id = "g000" + std::to_string(k) + "_0000_a0_p0_y0";
    r.image = "images/" + r.id + ".jpg";
    r.coords = "coords/" + r.id + ".rcm";
    r.position = area.EnuToGeodetic({40.0 * k, -40, 560});
    r.attitude = {90.0 * k, -90, 0};
    r.ecef_from_cam = rim::EcefFromCamPose(r.position, r.attitude);
    r.camera = rim::PinholeCamera::FromHorizontalFov(64, 48, 60.0);
    r.ix = k;
    r.iy = r.ialt = r.ipitch = r.iyaw = 0;
    r.valid_fraction = 1;
  }
  rim::WriteViewsCsv(path, rows);
  std::vector<std::string> seeds = {rim::ReadFileToString(path)};
  std::remove(path.c_str());
  rows.resize(1);
  rim::WriteViewsCsv(path, rows);
  seeds.push_back(rim::ReadFileToString(path));
  std::remove(path.c_str());
  return seeds;
}
