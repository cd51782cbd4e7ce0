// Hand-made torch.save files for tests: a pickle writer that emits the opcodes torch.save uses
// (and hostile ones), and a stored-zip writer laid out like PyTorchStreamWriter.
#pragma once

#include <cstdint>
#include <string>
#include <utility>
#include <vector>

namespace rim::test {

class PickleWriter {
 public:
  PickleWriter& Proto(int version = 2);
  PickleWriter& Op(uint8_t opcode);
  PickleWriter& Global(const std::string& module, const std::string& name);
  PickleWriter& Str(const std::string& s);  // BINUNICODE
  PickleWriter& Int(int64_t v);             // BININT1/BININT2/BININT/LONG1
  PickleWriter& Float(double v);            // BINFLOAT
  PickleWriter& Raw(const std::string& bytes);
  PickleWriter& Mark() { return Op('('); }
  PickleWriter& EmptyTuple() { return Op(')'); }
  PickleWriter& EmptyDict() { return Op('}'); }
  PickleWriter& EmptyList() { return Op(']'); }
  PickleWriter& Tuple() { return Op('t'); }
  PickleWriter& Reduce() { return Op('R'); }
  PickleWriter& Build() { return Op('b'); }
  PickleWriter& SetItem() { return Op('s'); }
  PickleWriter& SetItems() { return Op('u'); }
  PickleWriter& Append() { return Op('a'); }
  PickleWriter& False() { return Op(0x89); }
  PickleWriter& None() { return Op('N'); }
  PickleWriter& Put(uint8_t i) {
    Op('q');
    return Op(i);
  }
  PickleWriter& Get(uint8_t i) {
    Op('h');
    return Op(i);
  }
  PickleWriter& Stop() { return Op('.'); }

  // collections.OrderedDict() on the stack.
  PickleWriter& OrderedDict();
  // torch._utils._rebuild_tensor_v2(<storage key of `storage_type` with `numel` elements>,
  //                                  offset, sizes, strides, False, OrderedDict()) on the stack.
  PickleWriter& Tensor(const std::string& storage_type, const std::string& key, int64_t numel,
                       int64_t offset, const std::vector<int64_t>& sizes,
                       const std::vector<int64_t>& strides);

  const std::string& bytes() const { return bytes_; }

 private:
  std::string bytes_;
};

struct ZipOptions {
  bool zip64 = false;   // write ZIP64 records even though nothing needs them
  bool align = true;    // pad local headers so data starts on 64-byte boundaries
  uint16_t method = 0;  // compression method written in the headers (0 = stored)
};

// A stored zip with the given entries, in order.
std::string MakeZip(const std::vector<std::pair<std::string, std::string>>& entries,
                    const ZipOptions& options = {});

// A torch.save-like archive: <prefix>/data.pkl, <prefix>/data/<key> for each storage,
// <prefix>/version.
std::string MakeTorchFile(const std::string& pickle,
                          const std::vector<std::pair<std::string, std::string>>& storages,
                          const std::string& prefix = "archive", const ZipOptions& options = {});

// Little-endian bytes of a float32/int64/... array.
template <typename T>
std::string RawBytes(const std::vector<T>& values) {
  return std::string(reinterpret_cast<const char*>(values.data()), values.size() * sizeof(T));
}

}  // namespace rim::test
