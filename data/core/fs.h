// File helpers shared by every writer: whole-file reads with clear errors, and atomic writes
// (write to "<path>.tmp-<pid>", fsync, rename) so an interrupted command never leaves a
// half-written file behind.
#pragma once

#include <cstdint>
#include <functional>
#include <iosfwd>
#include <string>
#include <vector>

namespace rim {

// Reads a whole file; throws rim::Error naming the path when it cannot.
std::string ReadFileToString(const std::string& path);

// Size in bytes; throws when the file does not exist or is not a regular file.
uint64_t FileSize(const std::string& path);

// Calls `write` with a stream to a temporary sibling file and renames it over `path` once the
// stream is flushed and closed. On any exception the temporary file is removed and `path` is
// left untouched.
void WriteFileAtomic(const std::string& path, const std::function<void(std::ostream&)>& write);
void WriteFileAtomic(const std::string& path, const std::string& contents);

}  // namespace rim
