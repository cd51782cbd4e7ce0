#include "infer/core/memory.h"

#include <dlfcn.h>
#include <malloc.h>
#include <sys/resource.h>

#include <fstream>
#include <string>

namespace rim {
namespace {

// A "Name:   N kB" line of /proc/self/status in bytes, or -1.
int64_t StatusBytes(const char* name) {
  std::ifstream in("/proc/self/status");
  const std::string key = std::string(name) + ":";
  std::string line;
  while (std::getline(in, line)) {
    if (line.rfind(key, 0) == 0) return std::stoll(line.substr(key.size())) * 1024;
  }
  return -1;
}

}  // namespace

int64_t PeakRssBytes() {
  const int64_t hwm = StatusBytes("VmHWM");
  if (hwm >= 0) return hwm;
  struct rusage usage {};
  getrusage(RUSAGE_SELF, &usage);
  return static_cast<int64_t>(usage.ru_maxrss) * 1024;
}

int64_t RssBytes() { return StatusBytes("VmRSS"); }

bool ResetPeakRss() {
  std::ofstream out("/proc/self/clear_refs");
  if (!out) return false;
  out << "5";
  return static_cast<bool>(out.flush());
}

void ReleaseFreeMemory() {
  using Release = void (*)();
  if (auto release =
          reinterpret_cast<Release>(dlsym(RTLD_DEFAULT, "MallocExtension_ReleaseFreeMemory"))) {
    release();
  } else {
    malloc_trim(0);
  }
}

}  // namespace rim
