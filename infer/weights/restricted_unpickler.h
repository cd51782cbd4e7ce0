// A restricted unpickler for the data.pkl of a torch.save archive: it interprets the pickle
// opcodes (protocols 2-4) into inert values and never imports or calls anything.
//
// GLOBAL/STACK_GLOBAL names are looked up in a fixed table (KnownGlobal); any other name raises
// rim::Error naming it ("refused pickle global 'os.system'"). The accepted names are:
//   - collections.OrderedDict (a state dict; BUILD attributes such as _metadata are ignored),
//   - torch._utils._rebuild_tensor_v2 / _rebuild_parameter / _rebuild_parameter_with_state and
//     torch._tensor._rebuild_from_type_v2 (tensors and nn.Parameters),
//   - torch.<T>Storage for Float, Half, BFloat16, Double, Long, Int, Short, Char, Byte, Bool,
//     ComplexFloat, ComplexDouble (only as the storage type inside a persistent id),
//   - torch.Tensor, torch.nn.parameter.Parameter (only as _rebuild_from_type_v2's type),
//   - torch.Size (a tuple), torch.device (a string), _codecs.encode (bytes, as protocol 2 writes
//     them),
//   - the containers a Lightning/training checkpoint carries: AttributeDict of pytorch_lightning /
//     lightning_fabric / lightning.fabric and argparse.Namespace (dicts), and numpy scalars/arrays
//     (numpy.core.multiarray.scalar / _reconstruct, numpy.dtype, numpy.ndarray), which become
//     opaque placeholders: their contents are never interpreted.
//
// Sizes are bounded by the pickle itself (strings by the remaining bytes, memo indices kept in a
// map, integers limited to 64 bits); all values live in an arena owned by the Unpickler, so
// reference cycles built by a hostile pickle cannot leak or recurse.
#pragma once

#include <ATen/core/Tensor.h>

#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <string_view>
#include <unordered_map>
#include <utility>
#include <vector>

namespace rim::weights::pickle {

// The globals the unpickler knows (see the header comment).
enum class Global {
  kNone,
  kOrderedDict,
  kRebuildTensorV2,
  kRebuildParameter,
  kRebuildParameterWithState,
  kRebuildFromTypeV2,
  kStorageType,
  kTensorType,
  kTorchSize,
  kTorchDevice,
  kCodecsEncode,
  kAttributeDict,
  kNamespace,
  kOpaque,
};

struct Value {
  enum class Kind {
    kNone,
    kBool,
    kInt,
    kFloat,
    kString,  // str (UTF-8) and, from BINSTRING/_codecs.encode, bytes
    kTuple,
    kList,
    kDict,
    kGlobal,   // a name from the table; `global` says which, `dtype` for storage types
    kStorage,  // a persistent-id storage: `tensor` is its flat 1-D CPU tensor
    kTensor,
    kOpaque,  // an object we keep but never look into (numpy values)
  };
  explicit Value(Kind k) : kind(k) {}

  Kind kind;
  int64_t i = 0;              // kInt, kBool
  double f = 0;               // kFloat
  std::string s;              // kString; kGlobal: "module.name"; kStorage: its key
  std::vector<Value*> items;  // kTuple, kList
  std::vector<std::pair<Value*, Value*>> entries;  // kDict, in insertion order
  Global global = Global::kNone;  // kGlobal: which; kDict: the class that made it (or kNone)
  at::ScalarType dtype = at::ScalarType::Undefined;  // kGlobal storage types, kStorage
  at::Tensor tensor;                                 // kStorage, kTensor
};

const char* KindName(Value::Kind kind);

class Unpickler {
 public:
  // Resolves a BINPERSID: receives the persistent id (a tuple) and returns the storage value
  // (made with New()).
  using PersistentLoad = std::function<Value*(Unpickler&, const Value& pid)>;

  Unpickler(std::string_view data, std::string what, PersistentLoad persistent_load);

  // Interprets the pickle up to STOP and returns the top value (owned by this object).
  Value* Run();

  Value* New(Value::Kind kind);
  const std::string& what() const { return what_; }
  // Number of values allocated so far (bounds the work of walking the result).
  size_t num_values() const { return arena_.size(); }
  // Dense byte size allowed for one tensor (defaults to the pickle's size; the checkpoint reader
  // sets it to the file size).
  void set_max_tensor_bytes(uint64_t n) { max_tensor_bytes_ = n; }

 private:
  uint8_t Byte();
  uint64_t Uint(int n);  // little-endian
  std::string_view Bytes(uint64_t n);
  std::string_view Line();
  Value* Pop();
  Value* Top();
  std::vector<Value*> PopToMark();
  Value* GlobalValue(std::string_view module, std::string_view name);
  Value* Call(Value* callable, Value* args);
  Value* RebuildTensor(const Value& args);
  void Build(Value* obj, Value* state);
  void SetItems(Value* dict, const std::vector<Value*>& kv, size_t begin);
  void Append(Value* list, Value* item);
  void Memoize(uint64_t index);

  std::string_view data_;
  size_t pos_ = 0;
  std::string what_;
  PersistentLoad persistent_load_;
  uint64_t max_tensor_bytes_;
  std::vector<std::unique_ptr<Value>> arena_;
  std::vector<Value*> stack_;
  std::vector<size_t> marks_;
  std::unordered_map<uint64_t, Value*> memo_;
};

}  // namespace rim::weights::pickle
