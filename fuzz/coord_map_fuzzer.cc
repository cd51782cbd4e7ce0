// Fuzz target over the coordinate-map reader (data/db/coord_map.h, issue 17): any bytes are
// either refused with a rim::Error or give a map whose every pixel can be read. Any other
// exception, crash or sanitizer report is a finding. Built two ways:
//   - libFuzzer (clang, -DRIM_BUILD_FUZZERS=ON): build-fuzz/fuzz/coord_map_fuzzer CORPUS
//   - the bounded-time driver of the normal build (fuzz/driver.cc, AddressSanitizer with g++):
//     build/tests/robustness/coord_map_fuzz --seconds 25 (ctest fuzz_coord_map, part of
//     scripts/test)
#include <cmath>
#include <cstdint>
#include <string>
#include <vector>

#include "data/core/check.h"
#include "data/db/coord_map.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string bytes(reinterpret_cast<const char*>(data), size);
  try {
    const rim::CoordinateMap m = rim::CoordinateMap::Decode(bytes, "fuzz.rcm");
    int64_t valid = 0;
    for (int r = 0; r < m.height(); ++r) {
      for (int c = 0; c < m.width(); ++c) {
        if (!m.valid(c, r)) continue;
        ++valid;
        const auto p = m.PointAtPixel(c, r);
        if (!p || !p->allFinite()) __builtin_trap();  // a valid pixel must give a finite point
      }
    }
    if (valid != m.num_valid()) __builtin_trap();  // the header's count is the payload's
    (void)m.Sample(0.5 * m.width(), 0.5 * m.height());
    (void)m.Sample(-1.0, 1e9);
  } catch (const rim::Error&) {
  }
  return 0;
}

// Seeds for the driver (and, written with --write-seeds, a corpus for libFuzzer): small valid maps.
std::vector<std::string> RimFuzzSeeds() {
  std::vector<std::string> seeds;
  const rim::PinholeCamera cam = rim::PinholeCamera::FromFocal(8, 6, 10.0);
  for (int variant = 0; variant < 3; ++variant) {
    std::vector<float> depth(48, 100.0f + variant);
    depth[3] = NAN;
    if (variant == 2) {
      for (size_t i = 0; i < depth.size(); i += 2) depth[i] = NAN;
    }
    seeds.push_back(
        rim::CoordinateMap::FromDepth(cam, rim::Rigid3d(), Eigen::Vector3d(1, 2, 3), depth)
            .Encode());
  }
  return seeds;
}
