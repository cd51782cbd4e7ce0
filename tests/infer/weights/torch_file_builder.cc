#include "tests/infer/weights/torch_file_builder.h"

#include <cstring>

namespace rim::test {
namespace {

void Le(std::string& out, uint64_t v, int n) {
  for (int i = 0; i < n; ++i) out.push_back(char((v >> (8 * i)) & 0xff));
}

}  // namespace

PickleWriter& PickleWriter::Proto(int version) {
  Op(0x80);
  return Op(uint8_t(version));
}

PickleWriter& PickleWriter::Op(uint8_t opcode) {
  bytes_.push_back(char(opcode));
  return *this;
}

PickleWriter& PickleWriter::Raw(const std::string& bytes) {
  bytes_ += bytes;
  return *this;
}

PickleWriter& PickleWriter::Global(const std::string& module, const std::string& name) {
  Op('c');
  bytes_ += module + "\n" + name + "\n";
  return *this;
}

PickleWriter& PickleWriter::Str(const std::string& s) {
  Op('X');
  Le(bytes_, s.size(), 4);
  bytes_ += s;
  return *this;
}

PickleWriter& PickleWriter::Int(int64_t v) {
  if (v >= 0 && v < 256) {
    Op('K');
    Le(bytes_, uint64_t(v), 1);
  } else if (v >= 0 && v < 65536) {
    Op('M');
    Le(bytes_, uint64_t(v), 2);
  } else if (v >= INT32_MIN && v <= INT32_MAX) {
    Op('J');
    Le(bytes_, uint64_t(uint32_t(int32_t(v))), 4);
  } else {
    Op(0x8a);
    Op(8);
    Le(bytes_, uint64_t(v), 8);
  }
  return *this;
}

PickleWriter& PickleWriter::Float(double v) {
  Op('G');
  uint64_t u;
  std::memcpy(&u, &v, 8);
  for (int i = 7; i >= 0; --i) bytes_.push_back(char((u >> (8 * i)) & 0xff));
  return *this;
}

PickleWriter& PickleWriter::OrderedDict() {
  Global("collections", "OrderedDict");
  EmptyTuple();
  return Reduce();
}

PickleWriter& PickleWriter::Tensor(const std::string& storage_type, const std::string& key,
                                   int64_t numel, int64_t offset, const std::vector<int64_t>& sizes,
                                   const std::vector<int64_t>& strides) {
  Global("torch._utils", "_rebuild_tensor_v2");
  Mark();
  Mark();
  Str("storage");
  Global("torch", storage_type);
  Str(key);
  Str("cpu");
  Int(numel);
  Tuple();
  Op('Q');
  Int(offset);
  Mark();
  for (int64_t s : sizes) Int(s);
  Tuple();
  Mark();
  for (int64_t s : strides) Int(s);
  Tuple();
  False();
  OrderedDict();
  Tuple();
  return Reduce();
}

std::string MakeZip(const std::vector<std::pair<std::string, std::string>>& entries,
                    const ZipOptions& options) {
  std::string out, central;
  for (const auto& [name, data] : entries) {
    const uint64_t local = out.size();
    Le(out, 0x04034b50, 4);
    Le(out, options.zip64 ? 45 : 20, 2);  // version needed
    Le(out, 0, 2);                        // flags
    Le(out, options.method, 2);
    Le(out, 0, 4);  // time, date
    Le(out, 0, 4);  // crc (not checked by the reader)
    Le(out, data.size(), 4);
    Le(out, data.size(), 4);
    Le(out, name.size(), 2);
    size_t pad = 0;
    if (options.align) {
      const size_t start = out.size() + 2 + name.size() + 4;
      pad = (64 - start % 64) % 64;
    }
    Le(out, options.align ? 4 + pad : 0, 2);
    out += name;
    if (options.align) {
      Le(out, 0x4246, 2);  // "FB", the padding field PyTorchStreamWriter writes
      Le(out, pad, 2);
      out.append(pad, 'Z');
    }
    out += data;

    Le(central, 0x02014b50, 4);
    Le(central, 45, 2);
    Le(central, options.zip64 ? 45 : 20, 2);
    Le(central, 0, 2);
    Le(central, options.method, 2);
    Le(central, 0, 4);
    Le(central, 0, 4);
    Le(central, options.zip64 ? 0xffffffff : data.size(), 4);
    Le(central, options.zip64 ? 0xffffffff : data.size(), 4);
    Le(central, name.size(), 2);
    Le(central, options.zip64 ? 4 + 24 : 0, 2);
    Le(central, 0, 2);  // comment
    Le(central, 0, 2);  // disk
    Le(central, 0, 2);  // internal attributes
    Le(central, 0, 4);  // external attributes
    Le(central, options.zip64 ? 0xffffffff : local, 4);
    central += name;
    if (options.zip64) {
      Le(central, 0x0001, 2);
      Le(central, 24, 2);
      Le(central, data.size(), 8);
      Le(central, data.size(), 8);
      Le(central, local, 8);
    }
  }
  const uint64_t cd_offset = out.size();
  out += central;
  if (options.zip64) {
    const uint64_t z64 = out.size();
    Le(out, 0x06064b50, 4);
    Le(out, 44, 8);
    Le(out, 45, 2);
    Le(out, 45, 2);
    Le(out, 0, 4);
    Le(out, 0, 4);
    Le(out, entries.size(), 8);
    Le(out, entries.size(), 8);
    Le(out, central.size(), 8);
    Le(out, cd_offset, 8);
    Le(out, 0x07064b50, 4);
    Le(out, 0, 4);
    Le(out, z64, 8);
    Le(out, 1, 4);
  }
  Le(out, 0x06054b50, 4);
  Le(out, 0, 2);
  Le(out, 0, 2);
  Le(out, options.zip64 ? 0xffff : entries.size(), 2);
  Le(out, options.zip64 ? 0xffff : entries.size(), 2);
  Le(out, options.zip64 ? 0xffffffff : central.size(), 4);
  Le(out, options.zip64 ? 0xffffffff : cd_offset, 4);
  Le(out, 0, 2);
  return out;
}

std::string MakeTorchFile(const std::string& pickle,
                          const std::vector<std::pair<std::string, std::string>>& storages,
                          const std::string& prefix, const ZipOptions& options) {
  std::vector<std::pair<std::string, std::string>> entries;
  entries.emplace_back(prefix + "/data.pkl", pickle);
  for (const auto& [key, data] : storages) entries.emplace_back(prefix + "/data/" + key, data);
  entries.emplace_back(prefix + "/version", "3\n");
  return MakeZip(entries, options);
}

}  // namespace rim::test
