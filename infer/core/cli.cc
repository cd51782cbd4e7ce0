#include "infer/core/cli.h"

#include <CLI/CLI.hpp>

#include <map>

namespace rim {

CLI::Option* AddPrecisionFlag(CLI::App* c, Precision& precision, const std::string& help) {
  std::map<std::string, Precision> names(PrecisionChoices().begin(), PrecisionChoices().end());
  return c
      ->add_option("--precision", precision, help + " (default " + PrecisionName(precision) + ")")
      ->transform(CLI::CheckedTransformer(names));
}

}  // namespace rim
