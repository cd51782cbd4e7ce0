// A read-only memory map of a whole file, so checkpoint readers copy each tensor straight from
// the page cache into its own memory instead of first reading the file into a heap buffer: the
// peak memory of a load is about one copy of the weights, not two.
#pragma once

#include <cstddef>
#include <string>
#include <string_view>

namespace rim::weights {

class MappedFile {
 public:
  // Throws rim::Error naming the path when it cannot be opened or mapped.
  explicit MappedFile(const std::string& path);
  ~MappedFile();
  MappedFile(const MappedFile&) = delete;
  MappedFile& operator=(const MappedFile&) = delete;

  std::string_view bytes() const { return {static_cast<const char*>(data_), size_}; }
  // Drops the resident pages that lie wholly inside `range` (a part of bytes() already copied):
  // they no longer count toward the process's memory. Reading them again re-reads the file.
  void Release(std::string_view range) const;

 private:
  void* data_ = nullptr;
  size_t size_ = 0;
};

}  // namespace rim::weights
