// Command-line helpers for the choices every torch command shares: strings become the enums and
// c10::Device of the option structs here, at the command line, and nowhere else.
#pragma once

#include <CLI/App.hpp>

#include <string>
#include <utility>
#include <vector>

#include "infer/core/precision.h"

namespace rim {

// The precisions by name ("fp32", "bf16"), in that order (defined in precision.cc, whose
// ParsePrecision / PrecisionName read this list).
const std::vector<std::pair<std::string, Precision>>& PrecisionChoices();

// Adds `--precision fp32|bf16` to `c`, parsed into `precision` (another value is refused while
// parsing, naming the choices).
CLI::Option* AddPrecisionFlag(CLI::App* c, Precision& precision, const std::string& help);

}  // namespace rim
