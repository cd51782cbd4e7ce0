// A bounds-checked reader of the zip archives written by torch.save (PyTorchStreamWriter): entries
// are stored (method 0, uncompressed), located through the central directory; ZIP64 records are
// followed when a size or offset does not fit 32 bits (checkpoints over 4 GiB, e.g. ViT-g/14).
//
// Nothing is copied: entries are views into the caller's buffer, which must outlive the archive.
// Every offset and length is checked against the buffer before use; malformed, truncated or
// compressed archives raise rim::Error naming `what`.
#pragma once

#include <cstdint>
#include <string>
#include <string_view>
#include <unordered_map>
#include <vector>

namespace rim::weights {

class StoredZip {
 public:
  struct Entry {
    std::string name;
    std::string_view data;  // the entry's bytes inside the buffer
  };

  // Parses the central directory of `bytes`.
  StoredZip(std::string_view bytes, std::string what);

  const std::vector<Entry>& entries() const { return entries_; }
  // nullptr when absent.
  const Entry* Find(std::string_view name) const;
  const std::string& what() const { return what_; }

 private:
  std::string what_;
  std::vector<Entry> entries_;
  std::unordered_map<std::string, size_t> index_;
};

}  // namespace rim::weights
