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

// The network input size group of rim encode, match and export: `--size N` (square: both sides)
// or `--height` / `--width`, not both. The constructor adds the three flags to `c` (the sides'
// current values are their defaults); Resolve, in the command's callback, checks the group and
// applies --size to both sides.
class ImageSizeOptions {
 public:
  // `multiple`: a side must be a positive multiple of it (checked by Resolve), or 0 when the
  // command's options judge the sides (rim match: 8 for dedode-b, 14 otherwise) and Resolve
  // checks only that --size is positive; `sides`: the rule the help states ("multiple of 14").
  ImageSizeOptions(CLI::App* c, int& height, int& width, int multiple, const std::string& sides);

  // Refuses --size with --height or --width, and a side out of range, naming `command`
  // ("rim encode: --size must be a positive multiple of 14, got 100").
  void Resolve(const std::string& command) const;

 private:
  CLI::App* c_;
  int& height_;
  int& width_;
  int multiple_;
  int size_ = 0;
};

}  // namespace rim
