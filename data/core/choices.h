// Named choices: an enum's values with the names the command line, config files, manifests and
// reports use (Precision, localize::LocalMethod, train::FreezeKind, ...). Each enum keeps one
// list of (name, value) pairs; these look values and names up in it.
#pragma once

#include <string>
#include <utility>
#include <vector>

#include "data/core/check.h"

namespace rim {

template <typename E>
using Choices = std::vector<std::pair<std::string, E>>;

// "a, b, c" (for messages).
template <typename E>
std::string ChoiceList(const Choices<E>& choices, const char* separator = ", ") {
  std::string s;
  for (const auto& [name, value] : choices) s += (s.empty() ? "" : separator) + name;
  return s;
}

// The name of `value`; a value missing from the list (a cast integer) fails naming `what`.
template <typename E>
std::string ChoiceName(const Choices<E>& choices, E value, const char* what) {
  for (const auto& [name, v] : choices) {
    if (v == value) return name;
  }
  RIM_FAIL() << what << ": not one of " << ChoiceList(choices) << " (" << int(value) << ")";
}

// The value named `name`; another name fails: "<what> must be one of a, b, c, got 'x'".
template <typename E>
E ChoiceValue(const Choices<E>& choices, const std::string& name, const std::string& what) {
  for (const auto& [n, value] : choices) {
    if (n == name) return value;
  }
  RIM_FAIL() << what << " must be one of " << ChoiceList(choices) << ", got '" << name << "'";
}

}  // namespace rim
