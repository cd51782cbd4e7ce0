// Deterministic hashing for seeded procedural data (splitmix64 finaliser): the same values on
// every platform and standard library, unlike std:: distributions.
#pragma once

#include <cstdint>

namespace rim {

inline uint64_t SplitMix64(uint64_t z) {
  z += 0x9E3779B97F4A7C15ull;
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  return z ^ (z >> 31);
}

}  // namespace rim
