// This process's memory as the benchmarks report it: resident set size now and at its peak, the
// peak's reset, and handing the allocator's free pages back to the system. Linux (/proc/self).
#pragma once

#include <cstdint>

namespace rim {

// Peak resident set size in bytes: VmHWM of /proc/self/status, else getrusage's ru_maxrss.
int64_t PeakRssBytes();
// Resident set size now in bytes (VmRSS), or -1 when /proc/self/status does not say.
int64_t RssBytes();
// Resets VmHWM to the current RSS (/proc/self/clear_refs, Linux >= 4.0); false when not possible.
bool ResetPeakRss();
// Hands the allocator's free pages back to the system: tcmalloc's when it is loaded (the
// executables link it), else glibc's malloc_trim.
void ReleaseFreeMemory();

}  // namespace rim
