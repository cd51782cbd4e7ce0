#include "infer/core/cli.h"

#include <CLI/CLI.hpp>

#include <map>
#include <utility>

#include "data/core/check.h"

namespace rim {

CLI::Option* AddPrecisionFlag(CLI::App* c, Precision& precision, const std::string& help) {
  std::map<std::string, Precision> names(PrecisionChoices().begin(), PrecisionChoices().end());
  return c
      ->add_option("--precision", precision, help + " (default " + PrecisionName(precision) + ")")
      ->transform(CLI::CheckedTransformer(names));
}

ImageSizeOptions::ImageSizeOptions(CLI::App* c, int& height, int& width, int multiple,
                                   const std::string& sides)
    : c_(c), height_(height), width_(width), multiple_(multiple) {
  c->add_option("--size", size_,
                "square network input: sets --height and --width (" + sides + "; default " +
                    std::to_string(height) + ")");
  c->add_option("--height", height, "network input height (" + sides + ")")->capture_default_str();
  c->add_option("--width", width, "network input width (" + sides + ")")->capture_default_str();
}

void ImageSizeOptions::Resolve(const std::string& command) const {
  const bool size = c_->count("--size") > 0;
  RIM_CHECK(!size || (c_->count("--height") == 0 && c_->count("--width") == 0))
      << "rim " << command << ": --size sets both sides; give it or --height/--width, not both";
  // --size 0 or -14 are refused, not replaced by the default.
  if (multiple_ > 0) {
    RIM_CHECK(!size || (size_ >= multiple_ && size_ % multiple_ == 0))
        << "rim " << command << ": --size must be a positive multiple of " << multiple_ << ", got "
        << size_;
  } else {
    RIM_CHECK(!size || size_ > 0) << "rim " << command << ": --size must be positive, got "
                                  << size_;
  }
  if (size) height_ = width_ = size_;
  if (multiple_ == 0) return;
  for (const auto& [flag, v] :
       {std::pair<const char*, int>{"--height", height_}, {"--width", width_}}) {
    RIM_CHECK(v >= multiple_ && v % multiple_ == 0)
        << "rim " << command << ": " << flag << " must be a positive multiple of " << multiple_
        << ", got " << v;
  }
}

}  // namespace rim
