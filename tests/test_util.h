// Helpers for tests: the reference fixture root and scratch directories.
#pragma once

#include <string>

namespace rim::test {

// $RIM_REFERENCE_DIR when set, else ../shared/reference beside the source tree.
std::string ReferenceDir();

// A fresh empty directory under the system temp dir, removed by the caller's TearDown if wanted.
std::string MakeTempDir(const std::string& tag);

// The source tree root (for data files committed with the tests).
std::string SourceDir();

}  // namespace rim::test
