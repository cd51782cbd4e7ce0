// Small string helpers shared by every module (no torch).
#pragma once

#include <string_view>

namespace rim {

// Whether `s` begins with `prefix` (state-dict key prefixes, file magic, manifest headers).
inline bool StartsWith(std::string_view s, std::string_view prefix) {
  return s.size() >= prefix.size() && s.compare(0, prefix.size(), prefix) == 0;
}

// Whether `s` ends with `suffix`.
inline bool EndsWith(std::string_view s, std::string_view suffix) {
  return s.size() >= suffix.size() &&
         s.compare(s.size() - suffix.size(), suffix.size(), suffix) == 0;
}

}  // namespace rim
