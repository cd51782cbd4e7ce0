// A bounded-time fuzz driver for the normal (g++) build: runs a libFuzzer target
// (LLVMFuzzerTestOneInput) on random mutations of its seeds (RimFuzzSeeds) and of files given on
// the command line, for --seconds, under AddressSanitizer. Mutations derive from (seed, iteration)
// only, so a finding is reproduced with --seed S --iteration N. Exit status 0: no finding.
//
//   build/tests/robustness/coord_map_fuzz --seconds 25 [--seed 1] [--iteration N] [--write-seeds
//   DIR] [FILES...]
#include <sanitizer/common_interface_defs.h>
#include <unistd.h>

#include <chrono>
#include <csignal>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <random>
#include <sstream>
#include <string>
#include <vector>

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size);
std::vector<std::string> RimFuzzSeeds();

namespace {

uint64_t g_seed = 1;
long long g_iteration = -1;

void ReportIteration() {
  char buf[160];
  const int n =
      std::snprintf(buf, sizeof(buf), "\nfuzz driver: finding at --seed %llu --iteration %lld\n",
                    static_cast<unsigned long long>(g_seed), g_iteration);
  if (n > 0 && ::write(2, buf, static_cast<size_t>(n)) < 0) {
  }
}

void OnSignal(int sig) {
  ReportIteration();
  std::signal(sig, SIG_DFL);
  std::raise(sig);
}

// Byte-level mutations in the spirit of libFuzzer's: flips, interesting values, copies, erasures,
// insertions, truncation, and tokens of the formats (CSV separators, numbers that break parsers).
std::string Mutate(std::string s, std::mt19937_64& rng) {
  static const char* kTokens[] = {",",
                                  "\n",
                                  "\r\n",
                                  "..",
                                  "../",
                                  "/",
                                  "nan",
                                  "inf",
                                  "-inf",
                                  "1e308",
                                  "-1",
                                  "0",
                                  "4294967296",
                                  "99999999999999999999",
                                  "\xEF\xBB\xBF",
                                  "\"",
                                  "  "};
  static const uint64_t kValues[] = {0,
                                     1,
                                     0x7F,
                                     0x80,
                                     0xFF,
                                     0x7FFF,
                                     0xFFFF,
                                     0x7FFFFFFF,
                                     0xFFFFFFFF,
                                     0x7FF0000000000000ull,
                                     0x7FF8000000000000ull,
                                     0xFFFFFFFFFFFFFFFFull};
  const int rounds = 1 + static_cast<int>(rng() % 4);
  for (int k = 0; k < rounds; ++k) {
    const size_t n = s.size();
    const size_t at = n ? rng() % n : 0;
    switch (rng() % 8) {
      case 0:
        if (n) s[at] = static_cast<char>(s[at] ^ (1u << (rng() % 8)));
        break;
      case 1:
        if (n) s[at] = static_cast<char>(rng());
        break;
      case 2: {  // an interesting 1/2/4/8-byte little-endian value
        const uint64_t v = kValues[rng() % (sizeof(kValues) / sizeof(kValues[0]))];
        const size_t w = size_t(1) << (rng() % 4);
        if (at + w <= n) std::memcpy(&s[at], &v, w);
        break;
      }
      case 3:
        if (n) s.erase(at, 1 + rng() % std::min<size_t>(n - at, 16));
        break;
      case 4:
        s.insert(at, kTokens[rng() % (sizeof(kTokens) / sizeof(kTokens[0]))]);
        break;
      case 5:
        s.resize(n ? rng() % n : 0);
        break;
      case 6:
        if (n) {  // copy a chunk elsewhere
          const size_t len = 1 + rng() % std::min<size_t>(n - at, 64);
          s.insert(rng() % (n + 1), s.substr(at, len));
        }
        break;
      default:
        if (n) s.insert(at, std::string(1 + rng() % 8, static_cast<char>(rng())));
        break;
    }
  }
  return s;
}

}  // namespace

int main(int argc, char** argv) {
  double seconds = 10;
  long long only = -1;
  std::string write_seeds;
  std::vector<std::string> pool = RimFuzzSeeds();
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--seconds" && i + 1 < argc) {
      seconds = std::atof(argv[++i]);
    } else if (a == "--seed" && i + 1 < argc) {
      g_seed = std::strtoull(argv[++i], nullptr, 10);
    } else if (a == "--iteration" && i + 1 < argc) {
      only = std::atoll(argv[++i]);
    } else if (a == "--write-seeds" && i + 1 < argc) {
      write_seeds = argv[++i];
    } else {
      std::ifstream in(a, std::ios::binary);
      if (!in) {
        std::fprintf(stderr, "fuzz driver: cannot read '%s'\n", a.c_str());
        return 2;
      }
      std::ostringstream ss;
      ss << in.rdbuf();
      pool.push_back(ss.str());
    }
  }
  if (!write_seeds.empty()) {
    for (size_t k = 0; k < pool.size(); ++k) {
      std::ofstream(write_seeds + "/seed-" + std::to_string(k), std::ios::binary) << pool[k];
    }
    return 0;
  }
  if (pool.empty()) pool.emplace_back();
  __sanitizer_set_death_callback(ReportIteration);
  for (int sig : {SIGSEGV, SIGABRT, SIGBUS, SIGFPE, SIGILL}) std::signal(sig, OnSignal);
  // The seeds themselves first, then mutations until the time is up.
  for (const std::string& s : pool)
    LLVMFuzzerTestOneInput(reinterpret_cast<const uint8_t*>(s.data()), s.size());
  const auto end = std::chrono::steady_clock::now() + std::chrono::duration<double>(seconds);
  long long runs = 0;
  for (long long it = only >= 0 ? only : 0;; ++it) {
    if (only >= 0 ? it > only : std::chrono::steady_clock::now() >= end) break;
    g_iteration = it;
    std::mt19937_64 rng(g_seed * 0x9E3779B97F4A7C15ull + static_cast<uint64_t>(it));
    const std::string input = Mutate(pool[rng() % pool.size()], rng);
    LLVMFuzzerTestOneInput(reinterpret_cast<const uint8_t*>(input.data()), input.size());
    ++runs;
  }
  std::printf("fuzz driver: %lld inputs in %.0f s, no finding\n", runs, seconds);
  return 0;
}
