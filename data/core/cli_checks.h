// Every floating-point option is finite (issue 30, item 3): `--pnp-px 1e308`, `--lr inf` or
// `--detector-weight nan` are refused while the command line is parsed, naming the flag, instead
// of reaching a computation that fails later (or records null in run.json). Header-only, for the
// targets that link CLI11; no torch.
#pragma once

#include <CLI/CLI.hpp>

#include <cerrno>
#include <cfloat>
#include <cmath>
#include <cstdlib>
#include <string>

namespace rim {

// The validator's name (an option that has it is not given it twice).
constexpr const char* kFiniteValidatorName = "FINITE";

// A CLI11 validator: the value is a finite number within float range (|x| <= FLT_MAX; a larger
// one is inf once a float32 computation takes it). Text that is not a number is left to CLI11's
// own conversion, which refuses it.
inline CLI::Validator FiniteNumber() {
  return CLI::Validator(
      [](std::string& s) -> std::string {
        const char* begin = s.c_str();
        char* end = nullptr;
        errno = 0;
        const double x = std::strtod(begin, &end);
        if (end == begin) return {};  // not a number: CLI11's conversion says so
        if (!std::isfinite(x) || std::fabs(x) > FLT_MAX || errno == ERANGE)
          return "must be a finite number (|x| <= 3.4e38), got " + s;
        return {};
      },
      "", kFiniteValidatorName);
}

// Gives FiniteNumber to every floating-point option (CLI11 type FLOAT, lists included) of `app`
// and of its subcommands, recursively; options that have it already are left alone, so each
// command group calls it once its options are added, and the `rim` main once more for all.
inline void RequireFiniteFloats(CLI::App& app) {
  for (CLI::Option* opt : app.get_options()) {
    // "FLOAT", or "FLOAT:<description>" once another validator (CLI::Range) describes it
    if (opt->get_type_name().rfind("FLOAT", 0) != 0) continue;
    bool has = false;
    try {
      has = opt->get_validator(kFiniteValidatorName) != nullptr;
    } catch (const CLI::OptionNotFound&) {
    }
    if (!has) opt->check(FiniteNumber());
  }
  for (CLI::App* sub : app.get_subcommands([](CLI::App*) { return true; }))
    RequireFiniteFloats(*sub);
}

}  // namespace rim
