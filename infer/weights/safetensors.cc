#include "infer/weights/safetensors.h"

#include <ATen/ATen.h>
#include <nlohmann/json.hpp>

#include <algorithm>
#include <cstring>

#include "data/core/check.h"
#include "data/core/fs.h"
#include "infer/weights/mapped_file.h"

namespace rim::weights {
namespace {

struct DtypeInfo {
  const char* name;
  at::ScalarType type;
};

constexpr DtypeInfo kDtypes[] = {
    {"F64", at::kDouble}, {"F32", at::kFloat}, {"F16", at::kHalf},  {"BF16", at::kBFloat16},
    {"I64", at::kLong},   {"I32", at::kInt},   {"I16", at::kShort}, {"I8", at::kChar},
    {"U8", at::kByte},    {"BOOL", at::kBool},
};

at::ScalarType DtypeFromName(const std::string& name, const std::string& what,
                             const std::string& key) {
  for (const auto& d : kDtypes) {
    if (name == d.name) return d.type;
  }
  RIM_FAIL() << what << ": tensor '" << key << "' has unsupported dtype '" << name << "'";
}

const char* DtypeName(at::ScalarType type) {
  for (const auto& d : kDtypes) {
    if (type == d.type) return d.name;
  }
  RIM_FAIL() << "safetensors cannot store dtype " << c10::toString(type);
}

}  // namespace

SafetensorsFile ParseSafetensorsView(std::string_view bytes, const std::string& what,
                                     const std::function<void(std::string_view)>& copied) {
  RIM_CHECK_GE(bytes.size(), 8) << what << ": too short for a safetensors file (" << bytes.size()
                                << " bytes)";
  uint64_t header_len = 0;
  for (int i = 7; i >= 0; --i) header_len = (header_len << 8) | uint8_t(bytes[i]);
  RIM_CHECK(header_len <= bytes.size() - 8)
      << what << ": header length " << header_len << " exceeds the file size " << bytes.size();
  nlohmann::json header;
  try {
    header = nlohmann::json::parse(bytes.begin() + 8, bytes.begin() + 8 + long(header_len));
  } catch (const std::exception& e) {
    RIM_FAIL() << what << ": malformed safetensors header: " << e.what();
  }
  RIM_CHECK(header.is_object()) << what << ": safetensors header is not a JSON object";
  const uint64_t data_size = bytes.size() - 8 - header_len;
  const char* data = bytes.data() + 8 + header_len;

  SafetensorsFile out;
  struct Entry {
    std::string name;
    at::ScalarType type;
    std::vector<int64_t> shape;
    uint64_t begin, end;
  };
  std::vector<Entry> entries;
  for (auto it = header.begin(); it != header.end(); ++it) {
    if (it.key() == "__metadata__") {
      RIM_CHECK(it.value().is_object() || it.value().is_null())
          << what << ": __metadata__ must be an object";
      if (it.value().is_object()) {
        for (auto m = it.value().begin(); m != it.value().end(); ++m) {
          RIM_CHECK(m.value().is_string())
              << what << ": __metadata__ value of '" << m.key() << "' is not a string";
          out.metadata[m.key()] = m.value().get<std::string>();
        }
      }
      continue;
    }
    const auto& v = it.value();
    RIM_CHECK(v.is_object() && v.contains("dtype") && v.contains("shape") &&
              v.contains("data_offsets"))
        << what << ": tensor '" << it.key() << "' needs dtype, shape and data_offsets";
    RIM_CHECK(v["dtype"].is_string()) << what << ": tensor '" << it.key() << "' dtype not a string";
    Entry e;
    e.name = it.key();
    e.type = DtypeFromName(v["dtype"].get<std::string>(), what, e.name);
    RIM_CHECK(v["shape"].is_array()) << what << ": tensor '" << e.name << "' shape not a list";
    RIM_CHECK(v["shape"].size() <= 16) << what << ": tensor '" << e.name << "' has too many dims";
    uint64_t numel = 1;
    for (const auto& d : v["shape"]) {
      RIM_CHECK(d.is_number_unsigned())
          << what << ": tensor '" << e.name << "' has a negative or non-integer dimension";
      uint64_t dim = d.get<uint64_t>();
      RIM_CHECK(dim <= data_size && (dim == 0 || numel <= data_size / dim + 1))
          << what << ": tensor '" << e.name << "' shape is larger than the file";
      numel *= dim;
      e.shape.push_back(int64_t(dim));
    }
    const auto& off = v["data_offsets"];
    RIM_CHECK(off.is_array() && off.size() == 2 && off[0].is_number_unsigned() &&
              off[1].is_number_unsigned())
        << what << ": tensor '" << e.name << "' data_offsets must be two non-negative integers";
    e.begin = off[0].get<uint64_t>();
    e.end = off[1].get<uint64_t>();
    RIM_CHECK(e.begin <= e.end && e.end <= data_size)
        << what << ": tensor '" << e.name << "' data_offsets [" << e.begin << ", " << e.end
        << "] outside the data section of " << data_size << " bytes";
    const uint64_t expected = numel * c10::elementSize(e.type);
    RIM_CHECK(e.end - e.begin == expected)
        << what << ": tensor '" << e.name << "' holds " << (e.end - e.begin)
        << " bytes but its dtype and shape need " << expected;
    entries.push_back(std::move(e));
  }
  std::sort(entries.begin(), entries.end(), [](const Entry& a, const Entry& b) {
    return a.begin < b.begin || (a.begin == b.begin && a.end < b.end);
  });
  for (size_t i = 1; i < entries.size(); ++i) {
    RIM_CHECK(entries[i].begin >= entries[i - 1].end)
        << what << ": tensors '" << entries[i - 1].name << "' and '" << entries[i].name
        << "' overlap";
  }
  for (const auto& e : entries) {
    at::Tensor t = at::empty(e.shape, at::TensorOptions().dtype(e.type));
    if (e.end > e.begin) std::memcpy(t.data_ptr(), data + e.begin, e.end - e.begin);
    if (copied) copied(std::string_view(data + e.begin, size_t(e.end - e.begin)));
    out.tensors.Set(e.name, t);
  }
  return out;
}

SafetensorsFile ParseSafetensors(const std::string& bytes, const std::string& what) {
  return ParseSafetensorsView(bytes, what);
}

SafetensorsFile ReadSafetensors(const std::string& path) {
  MappedFile file(path);
  return ParseSafetensorsView(file.bytes(), path,
                              [&file](std::string_view range) { file.Release(range); });
}

std::string SerializeSafetensors(const TensorMap& tensors,
                                 const std::map<std::string, std::string>& metadata) {
  nlohmann::ordered_json header = nlohmann::ordered_json::object();
  if (!metadata.empty()) header["__metadata__"] = metadata;
  std::vector<at::Tensor> cpu;
  uint64_t offset = 0;
  for (const auto& [name, t] : tensors.items()) {
    RIM_CHECK(name != "__metadata__") << "a tensor cannot be named __metadata__";
    at::Tensor c = t.detach().to(at::kCPU).contiguous();
    const uint64_t nbytes = uint64_t(c.numel()) * c.element_size();
    header[name] = {{"dtype", DtypeName(c.scalar_type())},
                    {"shape", c.sizes().vec()},
                    {"data_offsets", {offset, offset + nbytes}}};
    offset += nbytes;
    cpu.push_back(c);
  }
  std::string json = header.dump();
  json.append((8 - json.size() % 8) % 8, ' ');
  std::string out;
  out.reserve(8 + json.size() + offset);
  uint64_t n = json.size();
  for (int i = 0; i < 8; ++i) out.push_back(char((n >> (8 * i)) & 0xff));
  out += json;
  for (const auto& c : cpu) {
    out.append(static_cast<const char*>(c.data_ptr()), size_t(c.numel()) * c.element_size());
  }
  return out;
}

void WriteSafetensors(const std::string& path, const TensorMap& tensors,
                      const std::map<std::string, std::string>& metadata) {
  WriteFileAtomic(path, SerializeSafetensors(tensors, metadata));
}

}  // namespace rim::weights
