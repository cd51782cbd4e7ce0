// Fuzz target over the queries.csv and pairs-file readers (ReadQueriesCsv, data/db/queries.h;
// ReadPairsCsv, data/db/pairs.h; issue 30, item 5): the first byte picks the reader, the rest is
// the file. Any bytes are either refused with a rim::Error or give rows that satisfy what the
// reader promises:
//   queries: unique ids, relative image paths inside the folder, a valid camera, a finite
//            ground-truth pose with a unit quaternion when one is given;
//   pairs:   no view paired with itself, no repeated (image_a, image_b), coordinate maps (.rcm) in
//            the coords columns only, overlaps in [0, 1].
// Any other exception, crash or sanitizer report is a finding. Built as views_csv_fuzzer.cc is
// (the bounded-time driver of the normal build: ctest fuzz_manifest_csv).
#include <unistd.h>

#include <cmath>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <set>
#include <string>
#include <utility>
#include <vector>

#include "data/core/check.h"
#include "data/db/pairs.h"
#include "data/db/queries.h"

namespace {

namespace fs = std::filesystem;

// A scratch folder per process that is a reference database (it holds views.csv), so that the
// pairs reader's containment check accepts paths inside it.
const std::string& ScratchDir() {
  static const std::string dir = [] {
    const std::string d = "/tmp/rim-manifest-fuzz-" + std::to_string(::getpid());
    fs::create_directories(d);
    std::ofstream(d + "/views.csv") << "id,image\n";
    // Removed when the process exits normally.
    static const struct Remover {
      std::string dir;
      ~Remover() {
        std::error_code ec;
        fs::remove_all(dir, ec);
      }
    } remover{d};
    return d;
  }();
  return dir;
}

bool LeavesFolder(const std::string& path) {
  if (path.empty() || path[0] == '/') return true;
  for (const auto& part : fs::path(path).lexically_normal()) {
    if (part == "..") return true;
  }
  return false;
}

void CheckQueries(const std::vector<rim::QueryRow>& rows) {
  std::set<std::string> ids;
  for (const rim::QueryRow& q : rows) {
    if (!ids.insert(q.id).second) __builtin_trap();  // duplicates are refused
    if (LeavesFolder(q.image)) __builtin_trap();
    if (q.camera.width <= 0 || q.camera.height <= 0 || !(q.camera.fx > 0)) __builtin_trap();
    if (q.ecef_from_cam) {
      if (!q.ecef_from_cam->translation.allFinite()) __builtin_trap();
      if (std::abs(q.ecef_from_cam->rotation.norm() - 1.0) > 1e-5) __builtin_trap();
    }
  }
}

void CheckPairs(const std::vector<rim::PairRow>& rows) {
  std::set<std::pair<std::string, std::string>> seen;
  auto rcm = [](const std::string& p) { return fs::path(p).extension() == ".rcm"; };
  for (const rim::PairRow& r : rows) {
    if (r.image_a == r.image_b) __builtin_trap();  // self-pairs are refused
    if (!seen.insert({r.image_a, r.image_b}).second) __builtin_trap();
    if (rcm(r.image_a) || rcm(r.image_b) || !rcm(r.coords_a) || !rcm(r.coords_b)) __builtin_trap();
    if (!(r.overlap >= 0 && r.overlap <= 1)) __builtin_trap();
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size == 0) return 0;
  const bool pairs = data[0] & 1;
  const std::string path = ScratchDir() + (pairs ? "/pairs.csv" : "/queries.csv");
  {
    std::ofstream out(path, std::ios::binary | std::ios::trunc);  // no fsync: thousands a second
    out.write(reinterpret_cast<const char*>(data) + 1, static_cast<std::streamsize>(size - 1));
  }
  try {
    if (pairs) {
      CheckPairs(rim::ReadPairsCsv(path));
    } else {
      CheckQueries(rim::ReadQueriesCsv(path));
    }
  } catch (const rim::Error&) {
  }
  return 0;
}

// Seeds: a query set with and without ground truth, and a pairs file of three pairs (the
// selector byte first).
std::vector<std::string> RimFuzzSeeds() {
  const std::string queries =
      "id,image,width,height,fx,fy,cx,cy,x_ecef,y_ecef,z_ecef,qw,qx,qy,qz\n"
      "q0,images/q0.jpg,64,48,50,50,32,24,4379000.5,497000.25,4600000.125,0.5,0.5,-0.5,0.5\n"
      "q1,images/q1.jpg,64,48,50,50,32,24,,,,,,,\n";
  const std::string header =
      "id_a,image_a,coords_a,id_b,image_b,coords_b,overlap,overlap_ab,overlap_ba,angle_deg,"
      "distance_m\n";
  std::string pairs = header;
  for (const auto& [a, b] : {std::pair<int, int>{0, 1}, {0, 2}, {1, 2}}) {
    const std::string ia = "v" + std::to_string(a), ib = "v" + std::to_string(b);
    pairs += ia + ",images/" + ia + ".png,coords/" + ia + ".rcm," + ib + ",images/" + ib +
             ".png,coords/" + ib + ".rcm,0.5,0.5,0.625,12.5,40\n";
  }
  return {std::string(1, '\0') + queries, std::string(1, '\1') + pairs};
}
