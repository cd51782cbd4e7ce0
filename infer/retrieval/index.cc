#include "infer/retrieval/index.h"

#include <torch/torch.h>

#include <algorithm>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <nlohmann/json.hpp>

#include "data/core/check.h"
#include "data/core/fs.h"
#include "infer/weights/mapped_file.h"
#include "infer/weights/safetensors.h"

namespace rim::retrieval {
namespace fs = std::filesystem;
namespace {

constexpr int kFormatVersion = 1;

at::ScalarType DtypeOf(const std::string& name, const std::string& path) {
  static const std::map<std::string, at::ScalarType> kTypes = {
      {"F64", at::kDouble}, {"F32", at::kFloat}, {"F16", at::kHalf}, {"BF16", at::kBFloat16},
      {"I64", at::kLong},   {"I32", at::kInt},   {"U8", at::kByte}};
  auto it = kTypes.find(name);
  RIM_CHECK(it != kTypes.end()) << path << ": unsupported dtype " << name;
  return it->second;
}

std::string PartName(int64_t first) {
  char buf[64];
  std::snprintf(buf, sizeof(buf), "part-%08lld.safetensors", static_cast<long long>(first));
  return buf;
}

std::map<std::string, std::string> IdentityMetadata(const IndexIdentity& id) {
  return {{"rim_index_version", std::to_string(kFormatVersion)},
          {"backend", id.backend},
          {"fingerprint", id.fingerprint},
          {"config", id.config}};
}

void CheckIdentity(const std::map<std::string, std::string>& meta, const IndexIdentity& expected,
                   const std::string& what) {
  auto get = [&](const std::string& k) {
    auto it = meta.find(k);
    return it == meta.end() ? std::string() : it->second;
  };
  RIM_CHECK(get("backend") == expected.backend && get("fingerprint") == expected.fingerprint)
      << what << " was built by backend '" << get("backend") << "' (model " << get("fingerprint")
      << ") but the model in use is backend '" << expected.backend << "' (model "
      << expected.fingerprint << "); rebuild the index with `rim index` for this model";
}

}  // namespace

std::string Fingerprint(const std::string& bytes) {
  uint64_t h = 0xcbf29ce484222325ull;  // FNV-1a 64-bit offset basis
  for (unsigned char c : bytes) {
    h ^= c;
    h *= 1099511628211ull;
  }
  char buf[17];
  std::snprintf(buf, sizeof(buf), "%016llx", static_cast<unsigned long long>(h));
  return buf;
}

std::string FingerprintTensors(const std::vector<std::pair<std::string, at::Tensor>>& tensors,
                               const std::string& config) {
  std::string bytes = config;
  for (const auto& [name, t] : tensors) {
    const at::Tensor c = t.detach().to(torch::kCPU).contiguous();
    bytes += name;
    bytes += c10::toString(c.scalar_type());
    for (int64_t s : c.sizes()) bytes += "," + std::to_string(s);
    bytes.append(static_cast<const char*>(c.data_ptr()), c.numel() * c.element_size());
  }
  return Fingerprint(bytes);
}

MappedTensors MappedTensors::Open(const std::string& path) {
  MappedTensors m;
  m.path_ = path;
  m.file_ = std::make_shared<weights::MappedFile>(path);
  const std::string_view bytes = m.file_->bytes();
  RIM_CHECK(bytes.size() >= 8) << path << ": too short for a safetensors file";
  uint64_t n = 0;
  for (int i = 0; i < 8; ++i) n |= uint64_t(static_cast<unsigned char>(bytes[i])) << (8 * i);
  RIM_CHECK(n <= bytes.size() - 8) << path << ": header length " << n << " exceeds the file";
  nlohmann::json header;
  try {
    header = nlohmann::json::parse(bytes.substr(8, n));
  } catch (const std::exception& e) {
    RIM_FAIL() << path << ": malformed safetensors header: " << e.what();
  }
  const char* data = bytes.data() + 8 + n;
  const uint64_t data_size = bytes.size() - 8 - n;
  for (auto it = header.begin(); it != header.end(); ++it) {
    if (it.key() == "__metadata__") {
      for (auto mt = it->begin(); mt != it->end(); ++mt)
        m.metadata_[mt.key()] = mt->get<std::string>();
      continue;
    }
    const auto& v = *it;
    const at::ScalarType type = DtypeOf(v.at("dtype").get<std::string>(), path);
    std::vector<int64_t> shape = v.at("shape").get<std::vector<int64_t>>();
    const uint64_t b = v.at("data_offsets")[0].get<uint64_t>(),
                   e = v.at("data_offsets")[1].get<uint64_t>();
    int64_t numel = 1;
    for (int64_t s : shape) numel *= s;
    RIM_CHECK(b <= e && e <= data_size && e - b == uint64_t(numel) * c10::elementSize(type))
        << path << ": tensor '" << it.key() << "' has inconsistent offsets";
    const char* p = data + b;
    at::Tensor t;
    if (reinterpret_cast<uintptr_t>(p) % c10::elementSize(type) == 0) {
      auto keep = m.file_;
      t = torch::from_blob(
          const_cast<char*>(p), shape, [keep](void*) {}, torch::TensorOptions().dtype(type));
    } else {  // misaligned (not written by us): copy
      t = torch::empty(shape, torch::TensorOptions().dtype(type));
      std::memcpy(t.data_ptr(), p, e - b);
    }
    m.tensors_[it.key()] = t;
  }
  return m;
}

const at::Tensor& MappedTensors::At(const std::string& name) const {
  auto it = tensors_.find(name);
  RIM_CHECK(it != tensors_.end()) << path_ << ": no tensor '" << name << "'";
  return it->second;
}

namespace {
nlohmann::json ViewsJson(const std::vector<IndexedView>& views) {
  nlohmann::json j = nlohmann::json::array();
  for (const IndexedView& v : views) {
    j.push_back({{"id", v.id},
                 {"image", v.image},
                 {"bytes", v.bytes},
                 {"mtime_ns", v.mtime_ns},
                 {"hash", v.hash}});
  }
  return j;
}
}  // namespace

IndexWriter::IndexWriter(const std::string& dir, const IndexIdentity& identity, int64_t num_views,
                         int64_t part_size, bool overwrite, std::vector<IndexedView> views)
    : dir_(dir),
      identity_(identity),
      num_views_(num_views),
      part_size_(part_size),
      views_(std::move(views)) {
  RIM_CHECK(num_views > 0) << "index " << dir << ": no views to index";
  RIM_CHECK(part_size > 0) << "index " << dir << ": part size must be positive, got " << part_size;
  RIM_CHECK(views_.empty() || static_cast<int64_t>(views_.size()) == num_views)
      << "index " << dir << ": " << views_.size() << " view records for " << num_views << " views";
  if (!views_.empty()) {
    std::string all;
    for (const IndexedView& v : views_) all += v.id + '\n' + v.hash + '\n';
    views_hash_ = Fingerprint(all);
  }
  fs::create_directories(dir);
  // Parts of another model or another partition are removed only when asked to.
  for (const auto& entry : fs::directory_iterator(dir)) {
    const std::string name = entry.path().filename().string();
    const bool ours = (name.rfind("part-", 0) == 0 || name.rfind("global", 0) == 0) &&
                      name.size() > 12 && name.compare(name.size() - 12, 12, ".safetensors") == 0;
    if (!ours) continue;
    const MappedTensors m = MappedTensors::Open(entry.path().string());
    bool same = false;
    try {
      CheckIdentity(m.metadata(), identity_, entry.path().string());
      const auto views_it = m.metadata().find("views");
      same = m.metadata().count("part_size") &&
             m.metadata().at("part_size") == std::to_string(part_size) &&
             m.metadata().count("num_views") &&
             m.metadata().at("num_views") == std::to_string(num_views) &&
             (views_it == m.metadata().end() ? std::string() : views_it->second) == views_hash_;
    } catch (const Error&) {
      if (!overwrite) throw;
    }
    if (!same) {
      RIM_CHECK(overwrite) << entry.path().string()
                           << " belongs to another index build (model, views, view "
                           << "count or part size differ); pass --overwrite to rebuild";
      fs::remove(entry.path());
    }
  }
  fs::remove(dir + "/index.json");
}

bool IndexWriter::HasPart(int64_t p) const {
  return fs::exists(dir_ + "/" + PartName(PartBegin(p)));
}

void IndexWriter::WritePart(int64_t p, const PartData& data, bool half_descriptors) const {
  const int64_t n = PartEnd(p) - PartBegin(p);
  RIM_CHECK(static_cast<int64_t>(data.views.size()) == n &&
            static_cast<int64_t>(data.globals.size()) == n)
      << "index part " << p << ": expected " << n << " views, got " << data.views.size();
  std::vector<at::Tensor> kp, sc, de, gl;
  at::Tensor counts = torch::empty({n}, torch::kLong);
  int64_t channels = -1;
  for (int64_t i = 0; i < n; ++i) {
    const ViewFeatures& v = data.views[i];
    RIM_CHECK(v.keypoints.dim() == 2 && v.keypoints.size(1) == 2 && v.descriptors.dim() == 2 &&
              v.descriptors.size(0) == v.keypoints.size(0) &&
              v.scores.numel() == v.keypoints.size(0))
        << "index part " << p << " view " << i << ": keypoints " << v.keypoints.sizes()
        << ", descriptors " << v.descriptors.sizes() << ", scores " << v.scores.sizes()
        << " disagree";
    if (channels < 0) channels = v.descriptors.size(1);
    RIM_CHECK(v.descriptors.size(1) == channels)
        << "index part " << p << ": descriptor widths differ";
    counts[i] = v.keypoints.size(0);
    kp.push_back(v.keypoints.to(torch::kCPU, torch::kFloat));
    sc.push_back(v.scores.reshape({-1}).to(torch::kCPU, torch::kFloat));
    de.push_back(v.descriptors.to(torch::kCPU, half_descriptors ? torch::kHalf : torch::kFloat));
    RIM_CHECK(data.globals[i].defined())
        << "index part " << p << " view " << i << ": no global descriptor";
    gl.push_back(data.globals[i].reshape({-1}).to(torch::kCPU, torch::kFloat));
  }
  weights::TensorMap t;
  t.Set("counts", counts);  // 8-byte, then 4-byte, then 2-byte dtypes keep every tensor aligned
  t.Set("global", torch::stack(gl));
  t.Set("keypoints", torch::cat(kp));
  t.Set("scores", torch::cat(sc));
  t.Set("descriptors", torch::cat(de));
  auto meta = IdentityMetadata(identity_);
  meta["part_size"] = std::to_string(part_size_);
  meta["num_views"] = std::to_string(num_views_);
  meta["first_view"] = std::to_string(PartBegin(p));
  if (!views_hash_.empty()) meta["views"] = views_hash_;
  weights::WriteSafetensors(dir_ + "/" + PartName(PartBegin(p)), t, meta);
}

void IndexWriter::Finish() const {
  std::vector<at::Tensor> globals;
  nlohmann::json parts = nlohmann::json::array();
  for (int64_t p = 0; p < num_parts(); ++p) {
    const std::string path = dir_ + "/" + PartName(PartBegin(p));
    RIM_CHECK(fs::exists(path)) << "index " << dir_ << ": part " << path << " is missing";
    const MappedTensors m = MappedTensors::Open(path);
    globals.push_back(m.At("global").clone());
    parts.push_back(PartName(PartBegin(p)));
  }
  weights::TensorMap t;
  t.Set("global", torch::cat(globals));
  auto meta = IdentityMetadata(identity_);
  meta["part_size"] = std::to_string(part_size_);
  meta["num_views"] = std::to_string(num_views_);
  if (!views_hash_.empty()) meta["views"] = views_hash_;
  weights::WriteSafetensors(dir_ + "/global.safetensors", t, meta);
  nlohmann::json j = {{"version", kFormatVersion},
                      {"backend", identity_.backend},
                      {"fingerprint", identity_.fingerprint},
                      {"config", identity_.config},
                      {"num_views", num_views_},
                      {"part_size", part_size_},
                      {"parts", parts}};
  if (!views_.empty()) j["views"] = ViewsJson(views_);
  WriteFileAtomic(dir_ + "/index.json", j.dump(2) + "\n");
}

bool DatabaseIndex::Exists(const std::string& dir) { return fs::exists(dir + "/index.json"); }

DatabaseIndex DatabaseIndex::Open(const std::string& dir, const IndexIdentity& expected) {
  const std::string json_path = dir + "/index.json";
  RIM_CHECK(fs::exists(json_path))
      << "index " << dir << " is missing or incomplete (no index.json); run `rim index`";
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(ReadFileToString(json_path));
  } catch (const nlohmann::json::exception& e) {
    RIM_FAIL() << json_path << ": malformed: " << e.what();
  }
  RIM_CHECK(j.value("version", 0) == kFormatVersion)
      << json_path << ": unsupported index version " << j.value("version", 0);
  DatabaseIndex index;
  index.identity_ = {j.at("backend").get<std::string>(), j.at("fingerprint").get<std::string>(),
                     j.value("config", std::string())};
  if (!expected.fingerprint.empty()) {
    CheckIdentity(IdentityMetadata(index.identity_), expected, "index " + dir);
  }
  index.dir_ = dir;
  index.num_views_ = j.at("num_views").get<int64_t>();
  if (j.contains("views")) {
    try {
      for (const auto& v : j.at("views")) {
        index.views_.push_back({v.at("id").get<std::string>(), v.at("image").get<std::string>(),
                                v.at("bytes").get<uint64_t>(), v.at("mtime_ns").get<int64_t>(),
                                v.at("hash").get<std::string>()});
      }
    } catch (const nlohmann::json::exception& e) {
      RIM_FAIL() << json_path << ": malformed \"views\": " << e.what();
    }
    RIM_CHECK(static_cast<int64_t>(index.views_.size()) == index.num_views_)
        << json_path << ": " << index.views_.size() << " view records for " << index.num_views_
        << " views";
  }
  const MappedTensors global = MappedTensors::Open(dir + "/global.safetensors");
  CheckIdentity(global.metadata(), index.identity_, dir + "/global.safetensors");
  index.global_ = global.At("global");
  RIM_CHECK(index.global_.dim() == 2 && index.global_.size(0) == index.num_views_)
      << dir << "/global.safetensors: " << index.global_.sizes() << " for " << index.num_views_
      << " views";
  int64_t first = 0;
  for (const auto& name : j.at("parts")) {
    const std::string path = dir + "/" + name.get<std::string>();
    MappedTensors m = MappedTensors::Open(path);
    CheckIdentity(m.metadata(), index.identity_, path);
    const at::Tensor counts = m.At("counts");
    std::vector<int64_t> offsets{0};
    const int64_t* c = counts.data_ptr<int64_t>();
    for (int64_t i = 0; i < counts.numel(); ++i) offsets.push_back(offsets.back() + c[i]);
    RIM_CHECK(m.At("keypoints").size(0) == offsets.back() &&
              m.At("descriptors").size(0) == offsets.back() &&
              m.At("scores").size(0) == offsets.back())
        << path << ": keypoint counts disagree with the stored arrays";
    index.part_first_.push_back(first);
    first += counts.numel();
    index.offsets_.push_back(std::move(offsets));
    index.parts_.push_back(std::move(m));
  }
  RIM_CHECK(first == index.num_views_)
      << "index " << dir << ": parts hold " << first << " views, expected " << index.num_views_;
  return index;
}

ViewFeatures DatabaseIndex::View(int64_t i) const {
  RIM_CHECK(i >= 0 && i < num_views_)
      << "index: view " << i << " out of range [0, " << num_views_ << ")";
  const size_t p =
      std::upper_bound(part_first_.begin(), part_first_.end(), i) - part_first_.begin() - 1;
  const int64_t local = i - part_first_[p];
  const int64_t b = offsets_[p][local], e = offsets_[p][local + 1];
  const MappedTensors& m = parts_[p];
  return {m.At("keypoints").narrow(0, b, e - b), m.At("scores").narrow(0, b, e - b),
          m.At("descriptors").narrow(0, b, e - b)};
}

}  // namespace rim::retrieval
