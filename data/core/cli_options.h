// Option helpers every command group shares (issue 33, item 5: each option once): `--seed`, with
// one help text and one range check. Header-only, for the targets that link CLI11; no torch.
#pragma once

#include <CLI/CLI.hpp>

#include <cerrno>
#include <cstdint>
#include <cstdlib>
#include <string>

namespace rim {

// The help of a seed option: what it seeds, and the values it takes.
inline std::string SeedHelp(const std::string& what) {
  return "seed of " + what + " (a whole number, 0 to 2^64-1)";
}

// A CLI11 validator: a seed is a whole number from 0 to 2^64-1 ("-1" is refused, not wrapped to
// 2^64-1; "1e3", "1.5" and 2^64 are refused, not truncated).
inline CLI::Validator SeedRange() {
  return CLI::Validator(
      [](std::string& s) -> std::string {
        bool digits = !s.empty();
        for (const char ch : s) digits = digits && ch >= '0' && ch <= '9';
        errno = 0;
        if (digits) std::strtoull(s.c_str(), nullptr, 10);
        if (!digits || errno == ERANGE)
          return "a seed is a whole number from 0 to 18446744073709551615, got " + s;
        return {};
      },
      "", "SEED");
}

// Adds `--seed` to `c`, parsed into `seed` (whose value is the default shown); `what`: what it
// seeds ("the trajectory and the degradations").
inline CLI::Option* AddSeedOption(CLI::App* c, uint64_t& seed, const std::string& what) {
  return c->add_option("--seed", seed, SeedHelp(what))->check(SeedRange())->capture_default_str();
}

}  // namespace rim
