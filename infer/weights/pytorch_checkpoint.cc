#include "infer/weights/pytorch_checkpoint.h"

#include <ATen/ATen.h>

#include <cstring>
#include <unordered_map>

#include "data/core/check.h"
#include "infer/weights/mapped_file.h"
#include "infer/weights/restricted_unpickler.h"
#include "infer/weights/zip_archive.h"

namespace rim::weights {
namespace {

using pickle::Value;
using Kind = Value::Kind;

// The archive's folder: torch.save names it after the file ("weights/data.pkl") or "archive".
std::string FindArchivePrefix(const StoredZip& zip) {
  for (const auto& e : zip.entries()) {
    const std::string& n = e.name;
    static const std::string kPkl = "data.pkl";
    if (n.size() < kPkl.size() || n.compare(n.size() - kPkl.size(), kPkl.size(), kPkl) != 0) {
      continue;
    }
    const std::string prefix = n.substr(0, n.size() - kPkl.size());
    if (prefix.empty() || (prefix.back() == '/' && prefix.find('/') == prefix.size() - 1)) {
      return prefix;
    }
  }
  RIM_FAIL() << zip.what()
             << ": zip archive without <archive>/data.pkl: not a torch.save checkpoint";
}

class Flattener {
 public:
  Flattener(const std::string& what, size_t budget) : what_(what), budget_(budget) {}

  void Walk(const Value& v, const std::string& path, int depth) {
    RIM_CHECK_LE(depth, kMaxDepth)
        << what_ << ": objects nested deeper than " << kMaxDepth << " levels at '" << path << "'";
    RIM_CHECK(visits_++ < budget_) << what_
                                   << ": object graph too large to walk (shared "
                                      "containers referenced many times)";
    switch (v.kind) {
      case Kind::kTensor:
        RIM_CHECK(!out_.Contains(path)) << what_ << ": two tensors named '" << path << "'";
        out_.Set(path, v.tensor);
        break;
      case Kind::kDict:
        for (const auto& [k, item] : v.entries) {
          std::string key;
          if (k->kind == Kind::kString) {
            key = k->s;
          } else if (k->kind == Kind::kInt) {
            key = std::to_string(k->i);
          } else {
            continue;  // keys that are not names (tuples, ...) cannot name a tensor
          }
          Walk(*item, path.empty() ? key : path + "." + key, depth + 1);
        }
        break;
      case Kind::kList:
      case Kind::kTuple:
        for (size_t i = 0; i < v.items.size(); ++i) {
          const std::string key = std::to_string(i);
          Walk(*v.items[i], path.empty() ? key : path + "." + key, depth + 1);
        }
        break;
      default:
        break;  // numbers, strings, opaque objects: not tensors
    }
  }

  TensorMap Take() { return std::move(out_); }

 private:
  static constexpr int kMaxDepth = 100;
  const std::string& what_;
  size_t budget_;
  size_t visits_ = 0;
  TensorMap out_;
};

}  // namespace

TensorMap ParseTorchCheckpointView(std::string_view bytes, const std::string& what,
                                   const std::function<void(std::string_view)>& copied) {
  if (!bytes.empty() && uint8_t(bytes[0]) == 0x80) {
    RIM_FAIL() << what
               << ": legacy (pre-1.6, non-zip) torch.save format is not supported; "
                  "re-save it with a current PyTorch";
  }
  StoredZip zip(bytes, what);
  const std::string prefix = FindArchivePrefix(zip);
  if (const auto* order = zip.Find(prefix + "byteorder")) {
    RIM_CHECK(order->data == "little")
        << what << ": byte order '" << std::string(order->data.substr(0, 16))
        << "' is not supported (only little-endian checkpoints)";
  }
  const StoredZip::Entry* pkl = zip.Find(prefix + "data.pkl");

  std::unordered_map<std::string, Value*> storages;
  auto load = [&](pickle::Unpickler& u, const Value& pid) -> Value* {
    // ('storage', <torch.XStorage>, key, location, numel)
    RIM_CHECK(pid.kind == Kind::kTuple && pid.items.size() == 5 &&
              pid.items[0]->kind == Kind::kString && pid.items[0]->s == "storage" &&
              pid.items[1]->kind == Kind::kGlobal &&
              pid.items[1]->global == pickle::Global::kStorageType &&
              pid.items[2]->kind == Kind::kString && pid.items[4]->kind == Kind::kInt)
        << what << ": malformed persistent id (expected ('storage', type, key, location, numel))";
    const std::string& key = pid.items[2]->s;
    const at::ScalarType dtype = pid.items[1]->dtype;
    const int64_t numel = pid.items[4]->i;
    auto it = storages.find(key);
    if (it != storages.end()) {
      RIM_CHECK(it->second->dtype == dtype && it->second->tensor.numel() == numel)
          << what << ": storage '" << key << "' is used with two different types or sizes";
      return it->second;
    }
    const StoredZip::Entry* entry = zip.Find(prefix + "data/" + key);
    RIM_CHECK(entry) << what << ": storage '" << key << "' is missing from the archive";
    const uint64_t elem = c10::elementSize(dtype);
    RIM_CHECK(numel >= 0 && uint64_t(numel) <= entry->data.size() / elem &&
              uint64_t(numel) * elem == entry->data.size())
        << what << ": storage '" << key << "' holds " << entry->data.size() << " bytes, not "
        << numel << " elements of " << c10::toString(dtype);
    Value* s = u.New(Kind::kStorage);
    s->s = key;
    s->dtype = dtype;
    s->tensor = at::empty({numel}, at::TensorOptions().dtype(dtype));
    if (numel > 0) std::memcpy(s->tensor.data_ptr(), entry->data.data(), entry->data.size());
    if (copied) copied(entry->data);
    storages.emplace(key, s);
    return s;
  };

  pickle::Unpickler unpickler(pkl->data, what, load);
  unpickler.set_max_tensor_bytes(bytes.size());
  const Value* root = unpickler.Run();
  Flattener flat(what, 2 * unpickler.num_values() + 16);
  flat.Walk(*root, "", 0);
  return flat.Take();
}

TensorMap ParseTorchCheckpoint(const std::string& bytes, const std::string& what) {
  return ParseTorchCheckpointView(bytes, what);
}

TensorMap ReadTorchCheckpoint(const std::string& path) {
  MappedFile file(path);
  return ParseTorchCheckpointView(file.bytes(), path,
                                  [&file](std::string_view range) { file.Release(range); });
}

}  // namespace rim::weights
