#include "infer/weights/restricted_unpickler.h"

#include <ATen/ATen.h>

#include <cstring>
#include <limits>

#include "data/core/check.h"

namespace rim::weights::pickle {
namespace {

using Kind = Value::Kind;

struct GlobalEntry {
  const char* module;
  const char* name;
  Global global;
  at::ScalarType dtype;
};

constexpr auto kUndef = at::ScalarType::Undefined;

const GlobalEntry kGlobals[] = {
    {"collections", "OrderedDict", Global::kOrderedDict, kUndef},
    {"torch._utils", "_rebuild_tensor_v2", Global::kRebuildTensorV2, kUndef},
    {"torch._utils", "_rebuild_parameter", Global::kRebuildParameter, kUndef},
    {"torch._utils", "_rebuild_parameter_with_state", Global::kRebuildParameterWithState, kUndef},
    {"torch._tensor", "_rebuild_from_type_v2", Global::kRebuildFromTypeV2, kUndef},
    {"torch", "FloatStorage", Global::kStorageType, at::kFloat},
    {"torch", "HalfStorage", Global::kStorageType, at::kHalf},
    {"torch", "BFloat16Storage", Global::kStorageType, at::kBFloat16},
    {"torch", "DoubleStorage", Global::kStorageType, at::kDouble},
    {"torch", "LongStorage", Global::kStorageType, at::kLong},
    {"torch", "IntStorage", Global::kStorageType, at::kInt},
    {"torch", "ShortStorage", Global::kStorageType, at::kShort},
    {"torch", "CharStorage", Global::kStorageType, at::kChar},
    {"torch", "ByteStorage", Global::kStorageType, at::kByte},
    {"torch", "BoolStorage", Global::kStorageType, at::kBool},
    {"torch", "ComplexFloatStorage", Global::kStorageType, at::kComplexFloat},
    {"torch", "ComplexDoubleStorage", Global::kStorageType, at::kComplexDouble},
    {"torch", "Tensor", Global::kTensorType, kUndef},
    {"torch.nn.parameter", "Parameter", Global::kTensorType, kUndef},
    {"torch", "Size", Global::kTorchSize, kUndef},
    {"torch", "device", Global::kTorchDevice, kUndef},
    {"_codecs", "encode", Global::kCodecsEncode, kUndef},
    {"pytorch_lightning.utilities.parsing", "AttributeDict", Global::kAttributeDict, kUndef},
    {"lightning_fabric.utilities.data", "AttributeDict", Global::kAttributeDict, kUndef},
    {"lightning.fabric.utilities.data", "AttributeDict", Global::kAttributeDict, kUndef},
    {"argparse", "Namespace", Global::kNamespace, kUndef},
    {"numpy.core.multiarray", "scalar", Global::kOpaque, kUndef},
    {"numpy.core.multiarray", "_reconstruct", Global::kOpaque, kUndef},
    {"numpy._core.multiarray", "scalar", Global::kOpaque, kUndef},
    {"numpy._core.multiarray", "_reconstruct", Global::kOpaque, kUndef},
    {"numpy", "dtype", Global::kOpaque, kUndef},
    {"numpy", "ndarray", Global::kOpaque, kUndef},
};

constexpr size_t kMaxDims = 64;

// Printable form of an untrusted name for error messages.
std::string Printable(std::string_view s) {
  std::string out;
  for (char c : s.substr(0, 200)) out += (c >= 0x20 && c < 0x7f) ? c : '?';
  if (s.size() > 200) out += "...";
  return out;
}

}  // namespace

const char* KindName(Kind kind) {
  switch (kind) {
    case Kind::kNone:
      return "None";
    case Kind::kBool:
      return "bool";
    case Kind::kInt:
      return "int";
    case Kind::kFloat:
      return "float";
    case Kind::kString:
      return "str";
    case Kind::kTuple:
      return "tuple";
    case Kind::kList:
      return "list";
    case Kind::kDict:
      return "dict";
    case Kind::kGlobal:
      return "global";
    case Kind::kStorage:
      return "storage";
    case Kind::kTensor:
      return "tensor";
    case Kind::kOpaque:
      return "opaque object";
  }
  return "?";
}

#define RIM_PICKLE_CHECK(cond) RIM_CHECK(cond) << what_ << ": data.pkl at byte " << pos_ << ": "

Unpickler::Unpickler(std::string_view data, std::string what, PersistentLoad persistent_load)
    : data_(data),
      what_(std::move(what)),
      persistent_load_(std::move(persistent_load)),
      max_tensor_bytes_(data.size()) {}

Value* Unpickler::New(Kind kind) {
  arena_.push_back(std::make_unique<Value>(kind));
  return arena_.back().get();
}

uint8_t Unpickler::Byte() {
  RIM_PICKLE_CHECK(pos_ < data_.size()) << "truncated pickle";
  return uint8_t(data_[pos_++]);
}

uint64_t Unpickler::Uint(int n) {
  std::string_view b = Bytes(uint64_t(n));
  uint64_t v = 0;
  for (int i = n - 1; i >= 0; --i) v = (v << 8) | uint8_t(b[size_t(i)]);
  return v;
}

std::string_view Unpickler::Bytes(uint64_t n) {
  RIM_PICKLE_CHECK(n <= data_.size() - pos_)
      << "truncated pickle (needs " << n << " bytes, " << (data_.size() - pos_) << " left)";
  std::string_view out = data_.substr(pos_, size_t(n));
  pos_ += size_t(n);
  return out;
}

std::string_view Unpickler::Line() {
  const size_t end = data_.find('\n', pos_);
  RIM_PICKLE_CHECK(end != std::string_view::npos) << "truncated pickle (unterminated line)";
  std::string_view out = data_.substr(pos_, end - pos_);
  pos_ = end + 1;
  return out;
}

Value* Unpickler::Pop() {
  RIM_PICKLE_CHECK(!stack_.empty() && (marks_.empty() || stack_.size() > marks_.back()))
      << "stack underflow";
  Value* v = stack_.back();
  stack_.pop_back();
  return v;
}

Value* Unpickler::Top() {
  RIM_PICKLE_CHECK(!stack_.empty() && (marks_.empty() || stack_.size() > marks_.back()))
      << "stack underflow";
  return stack_.back();
}

std::vector<Value*> Unpickler::PopToMark() {
  RIM_PICKLE_CHECK(!marks_.empty()) << "no MARK on the stack";
  const size_t mark = marks_.back();
  marks_.pop_back();
  std::vector<Value*> out(stack_.begin() + long(mark), stack_.end());
  stack_.resize(mark);
  return out;
}

void Unpickler::Memoize(uint64_t index) {
  RIM_PICKLE_CHECK(!stack_.empty()) << "memo store on an empty stack";
  memo_[index] = stack_.back();
}

Value* Unpickler::GlobalValue(std::string_view module, std::string_view name) {
  for (const auto& g : kGlobals) {
    if (module == g.module && name == g.name) {
      Value* v = New(Kind::kGlobal);
      v->s = std::string(module) + "." + std::string(name);
      v->global = g.global;
      v->dtype = g.dtype;
      return v;
    }
  }
  const bool torchscript = module.substr(0, 9) == "__torch__";
  RIM_FAIL() << what_ << ": refused pickle global '" << Printable(module) << "." << Printable(name)
             << "': only the classes and functions of a state dict are accepted"
             << (torchscript ? " (this is a TorchScript archive, not a state dict)" : "")
             << "; loading a checkpoint never runs code";
}

void Unpickler::SetItems(Value* dict, const std::vector<Value*>& kv, size_t begin) {
  RIM_PICKLE_CHECK(dict->kind == Kind::kDict)
      << "SETITEM(S) on a " << KindName(dict->kind) << ", not a dict";
  RIM_PICKLE_CHECK((kv.size() - begin) % 2 == 0) << "SETITEMS with an odd number of values";
  for (size_t i = begin; i + 1 < kv.size(); i += 2) dict->entries.emplace_back(kv[i], kv[i + 1]);
}

void Unpickler::Append(Value* list, Value* item) {
  RIM_PICKLE_CHECK(list->kind == Kind::kList)
      << "APPEND(S) on a " << KindName(list->kind) << ", not a list";
  list->items.push_back(item);
}

Value* Unpickler::RebuildTensor(const Value& args) {
  // _rebuild_tensor_v2(storage, storage_offset, size, stride, requires_grad, backward_hooks
  //                    [, metadata])
  RIM_PICKLE_CHECK(args.items.size() == 6 || args.items.size() == 7)
      << "_rebuild_tensor_v2 takes 6 or 7 arguments, got " << args.items.size();
  const Value& storage = *args.items[0];
  const Value& offset = *args.items[1];
  const Value& size = *args.items[2];
  const Value& stride = *args.items[3];
  RIM_PICKLE_CHECK(storage.kind == Kind::kStorage)
      << "_rebuild_tensor_v2: first argument is a " << KindName(storage.kind) << ", not a storage";
  RIM_PICKLE_CHECK(offset.kind == Kind::kInt && offset.i >= 0)
      << "_rebuild_tensor_v2: bad storage offset";
  RIM_PICKLE_CHECK((size.kind == Kind::kTuple || size.kind == Kind::kList) &&
                   (stride.kind == Kind::kTuple || stride.kind == Kind::kList))
      << "_rebuild_tensor_v2: size and stride must be tuples";
  RIM_PICKLE_CHECK(size.items.size() == stride.items.size() && size.items.size() <= kMaxDims)
      << "_rebuild_tensor_v2: " << size.items.size() << " sizes but " << stride.items.size()
      << " strides (at most " << kMaxDims << " dims)";
  const int64_t storage_numel = storage.tensor.numel();
  const uint64_t elem = uint64_t(storage.tensor.element_size());
  std::vector<int64_t> sizes, strides;
  uint64_t numel = 1;
  uint64_t last = uint64_t(offset.i);  // largest element index touched
  bool empty = false;
  for (size_t d = 0; d < size.items.size(); ++d) {
    const Value& sz = *size.items[d];
    const Value& st = *stride.items[d];
    RIM_PICKLE_CHECK(sz.kind == Kind::kInt && st.kind == Kind::kInt && sz.i >= 0 && st.i >= 0)
        << "_rebuild_tensor_v2: sizes and strides must be non-negative integers";
    sizes.push_back(sz.i);
    strides.push_back(st.i);
    if (sz.i == 0) empty = true;
  }
  if (!empty) {
    RIM_PICKLE_CHECK(last < uint64_t(storage_numel))
        << "tensor offset " << offset.i << " lies past its storage '" << storage.s << "' of "
        << storage_numel << " elements";
    for (size_t d = 0; d < sizes.size(); ++d) {
      const uint64_t n = uint64_t(sizes[d]);
      RIM_PICKLE_CHECK(numel <= max_tensor_bytes_ / elem / n)
          << "tensor of shape " << c10::IntArrayRef(sizes) << " is larger than the file";
      numel *= n;
      const uint64_t reach = uint64_t(strides[d]);
      RIM_PICKLE_CHECK(reach == 0 || n - 1 <= (uint64_t(storage_numel) - 1 - last) / reach)
          << "tensor of shape " << c10::IntArrayRef(sizes) << ", strides "
          << c10::IntArrayRef(strides) << " and offset " << offset.i
          << " reaches past its storage '" << storage.s << "' of " << storage_numel << " elements";
      last += (n - 1) * reach;
    }
  } else {
    RIM_PICKLE_CHECK(uint64_t(offset.i) <= uint64_t(storage_numel))
        << "empty tensor offset " << offset.i << " lies past its storage";
  }
  Value* t = New(Kind::kTensor);
  t->tensor = storage.tensor.as_strided(sizes, strides, offset.i);
  return t;
}

Value* Unpickler::Call(Value* callable, Value* args) {
  RIM_PICKLE_CHECK(callable->kind == Kind::kGlobal)
      << "REDUCE/NEWOBJ on a " << KindName(callable->kind) << ", not a known global";
  RIM_PICKLE_CHECK(args->kind == Kind::kTuple)
      << "arguments of " << callable->s << " are a " << KindName(args->kind) << ", not a tuple";
  const auto& a = args->items;
  switch (callable->global) {
    case Global::kOrderedDict:
    case Global::kAttributeDict:
    case Global::kNamespace: {
      RIM_PICKLE_CHECK(a.empty()) << callable->s << " called with arguments";
      Value* d = New(Kind::kDict);
      d->global = callable->global;
      return d;
    }
    case Global::kRebuildTensorV2:
      return RebuildTensor(*args);
    case Global::kRebuildParameter:
    case Global::kRebuildParameterWithState:
      RIM_PICKLE_CHECK(!a.empty() && a[0]->kind == Kind::kTensor)
          << callable->s << " needs a tensor as first argument";
      return a[0];
    case Global::kRebuildFromTypeV2: {
      // _rebuild_from_type_v2(func, type, args, state): func(*args), then the state is ignored.
      RIM_PICKLE_CHECK(a.size() == 4 && a[0]->kind == Kind::kGlobal &&
                       a[1]->kind == Kind::kGlobal && a[1]->global == Global::kTensorType &&
                       a[2]->kind == Kind::kTuple)
          << "_rebuild_from_type_v2 needs (function, tensor type, args, state)";
      const Global f = a[0]->global;
      RIM_PICKLE_CHECK(f == Global::kRebuildTensorV2 || f == Global::kRebuildParameter ||
                       f == Global::kRebuildParameterWithState)
          << "_rebuild_from_type_v2 of " << a[0]->s << " is not a tensor rebuild";
      return Call(a[0], a[2]);
    }
    case Global::kTorchSize: {
      RIM_PICKLE_CHECK(a.size() == 1 && (a[0]->kind == Kind::kTuple || a[0]->kind == Kind::kList))
          << "torch.Size needs one tuple";
      Value* t = New(Kind::kTuple);
      t->items = a[0]->items;
      return t;
    }
    case Global::kTorchDevice: {
      RIM_PICKLE_CHECK(!a.empty() && a.size() <= 2 && a[0]->kind == Kind::kString)
          << "torch.device needs a device string";
      Value* s = New(Kind::kString);
      s->s = a[0]->s;
      if (a.size() == 2 && a[1]->kind == Kind::kInt) s->s += ":" + std::to_string(a[1]->i);
      return s;
    }
    case Global::kCodecsEncode: {
      RIM_PICKLE_CHECK(a.size() == 2 && a[0]->kind == Kind::kString && a[1]->kind == Kind::kString)
          << "_codecs.encode needs (str, encoding)";
      Value* s = New(Kind::kString);
      s->s = a[0]->s;
      return s;
    }
    case Global::kOpaque:
      return New(Kind::kOpaque);
    case Global::kStorageType:
    case Global::kTensorType:
    case Global::kNone:
      break;
  }
  RIM_FAIL() << what_ << ": data.pkl at byte " << pos_ << ": " << callable->s
             << " cannot be called";
}

void Unpickler::Build(Value* obj, Value* state) {
  if (obj->kind == Kind::kOpaque) return;
  if (obj->kind == Kind::kTensor) return;  // tensor attributes (_rebuild_from_type_v2 state)
  RIM_PICKLE_CHECK(obj->kind == Kind::kDict && obj->global != Global::kNone)
      << "BUILD on a " << KindName(obj->kind);
  if (obj->global == Global::kNamespace) {
    // A Namespace's attributes are its contents.
    if (state->kind == Kind::kDict) {
      obj->entries.insert(obj->entries.end(), state->entries.begin(), state->entries.end());
    }
  }
  // OrderedDict/AttributeDict attributes (OrderedDict._metadata) are not entries: ignored.
}

Value* Unpickler::Run() {
  while (true) {
    const uint8_t op = Byte();
    switch (op) {
      case 0x80:  // PROTO
        RIM_PICKLE_CHECK(Byte() <= 5) << "unknown pickle protocol";
        break;
      case 0x95:  // FRAME
        Uint(8);
        break;
      case '.':  // STOP
      {
        Value* v = Pop();
        return v;
      }
      case '(':  // MARK
        marks_.push_back(stack_.size());
        break;
      case '0':  // POP
        Pop();
        break;
      case '1':  // POP_MARK
        PopToMark();
        break;
      case '2':  // DUP
        stack_.push_back(Top());
        break;
      case 'N':
        stack_.push_back(New(Kind::kNone));
        break;
      case 0x88:    // NEWTRUE
      case 0x89: {  // NEWFALSE
        Value* v = New(Kind::kBool);
        v->i = op == 0x88;
        stack_.push_back(v);
        break;
      }
      case 'J': {  // BININT
        Value* v = New(Kind::kInt);
        v->i = int32_t(uint32_t(Uint(4)));
        stack_.push_back(v);
        break;
      }
      case 'K':    // BININT1
      case 'M': {  // BININT2
        Value* v = New(Kind::kInt);
        v->i = int64_t(Uint(op == 'K' ? 1 : 2));
        stack_.push_back(v);
        break;
      }
      case 0x8a:    // LONG1
      case 0x8b: {  // LONG4
        const uint64_t n = op == 0x8a ? Byte() : Uint(4);
        RIM_PICKLE_CHECK(n <= 8) << "integer of " << n << " bytes does not fit 64 bits";
        std::string_view b = Bytes(n);
        uint64_t u = 0;
        for (size_t i = b.size(); i-- > 0;) u = (u << 8) | uint8_t(b[i]);
        if (n > 0 && n < 8 && (uint8_t(b[n - 1]) & 0x80)) u |= ~uint64_t(0) << (8 * n);
        Value* v = New(Kind::kInt);
        v->i = int64_t(u);
        stack_.push_back(v);
        break;
      }
      case 'G': {  // BINFLOAT, big-endian
        std::string_view b = Bytes(8);
        uint64_t u = 0;
        for (char c : b) u = (u << 8) | uint8_t(c);
        Value* v = New(Kind::kFloat);
        std::memcpy(&v->f, &u, 8);
        stack_.push_back(v);
        break;
      }
      case 'X':     // BINUNICODE
      case 0x8c:    // SHORT_BINUNICODE
      case 0x8d:    // BINUNICODE8
      case 'T':     // BINSTRING
      case 'U':     // SHORT_BINSTRING
      case 'B':     // BINBYTES
      case 'C':     // SHORT_BINBYTES
      case 0x8e: {  // BINBYTES8
        const int width = (op == 0x8c || op == 'U' || op == 'C') ? 1
                          : (op == 0x8d || op == 0x8e)           ? 8
                                                                 : 4;
        const uint64_t n = Uint(width);
        RIM_PICKLE_CHECK(!(op == 'T' && n > uint64_t(std::numeric_limits<int32_t>::max())))
            << "negative string length";
        Value* v = New(Kind::kString);
        v->s = std::string(Bytes(n));
        stack_.push_back(v);
        break;
      }
      case ')':
        stack_.push_back(New(Kind::kTuple));
        break;
      case ']':
        stack_.push_back(New(Kind::kList));
        break;
      case '}':
        stack_.push_back(New(Kind::kDict));
        break;
      case 0x8f:  // EMPTY_SET (kept as a list)
        stack_.push_back(New(Kind::kList));
        break;
      case 't':     // TUPLE
      case 'l':     // LIST
      case 0x91: {  // FROZENSET
        Value* v = New(op == 't' ? Kind::kTuple : Kind::kList);
        v->items = PopToMark();
        stack_.push_back(v);
        break;
      }
      case 0x85:    // TUPLE1
      case 0x86:    // TUPLE2
      case 0x87: {  // TUPLE3
        const size_t n = size_t(op - 0x84);
        Value* v = New(Kind::kTuple);
        v->items.resize(n);
        for (size_t i = n; i-- > 0;) v->items[i] = Pop();
        stack_.push_back(v);
        break;
      }
      case 'd': {  // DICT
        Value* v = New(Kind::kDict);
        SetItems(v, PopToMark(), 0);
        stack_.push_back(v);
        break;
      }
      case 'q':  // BINPUT
        Memoize(Byte());
        break;
      case 'r':  // LONG_BINPUT
        Memoize(Uint(4));
        break;
      case 0x94:  // MEMOIZE
        Memoize(memo_.size());
        break;
      case 'h':    // BINGET
      case 'j': {  // LONG_BINGET
        const uint64_t index = op == 'h' ? Byte() : Uint(4);
        auto it = memo_.find(index);
        RIM_PICKLE_CHECK(it != memo_.end()) << "memo key " << index << " was never stored";
        stack_.push_back(it->second);
        break;
      }
      case 'c': {  // GLOBAL
        std::string_view module = Line();
        std::string_view name = Line();
        stack_.push_back(GlobalValue(module, name));
        break;
      }
      case 0x93: {  // STACK_GLOBAL
        Value* name = Pop();
        Value* module = Pop();
        RIM_PICKLE_CHECK(name->kind == Kind::kString && module->kind == Kind::kString)
            << "STACK_GLOBAL needs two strings";
        stack_.push_back(GlobalValue(module->s, name->s));
        break;
      }
      case 'R':     // REDUCE
      case 0x81: {  // NEWOBJ
        Value* args = Pop();
        Value* callable = Pop();
        stack_.push_back(Call(callable, args));
        break;
      }
      case 0x92: {  // NEWOBJ_EX
        Value* kwargs = Pop();
        Value* args = Pop();
        Value* callable = Pop();
        RIM_PICKLE_CHECK(kwargs->kind == Kind::kDict && kwargs->entries.empty())
            << "NEWOBJ_EX with keyword arguments";
        stack_.push_back(Call(callable, args));
        break;
      }
      case 'b': {  // BUILD
        Value* state = Pop();
        Build(Top(), state);
        break;
      }
      case 'Q': {  // BINPERSID
        Value* pid = Pop();
        RIM_PICKLE_CHECK(persistent_load_) << "persistent id without a loader";
        stack_.push_back(persistent_load_(*this, *pid));
        break;
      }
      case 's': {  // SETITEM
        Value* value = Pop();
        Value* key = Pop();
        SetItems(Top(), {key, value}, 0);
        break;
      }
      case 'u': {  // SETITEMS
        std::vector<Value*> kv = PopToMark();
        SetItems(Top(), kv, 0);
        break;
      }
      case 'a': {  // APPEND
        Value* item = Pop();
        Append(Top(), item);
        break;
      }
      case 'e':     // APPENDS
      case 0x90: {  // ADDITEMS
        std::vector<Value*> items = PopToMark();
        Value* list = Top();
        for (Value* item : items) Append(list, item);
        break;
      }
      default: {
        --pos_;
        RIM_FAIL() << what_ << ": data.pkl at byte " << pos_ << ": unsupported pickle opcode 0x"
                   << std::hex << int(op)
                   << " (only the binary opcodes torch.save emits are accepted)";
      }
    }
  }
}

}  // namespace rim::weights::pickle
