// The database index (`rim index`, Section 3.5 of the RIM paper: the cached database tuples
// (g_i, K_i, D_i) computed once per database): for every reference view its global descriptor,
// its keypoints (image coordinates of the view, pixel centres at i + 0.5) with scores, and its
// local descriptors. Loaded by memory mapping, so opening a large index costs no copy and only
// the candidates a query touches are paged in.
//
// On disk, a folder:
//   index.json                 format version, backend, model fingerprint, dimensions, parts
//   global.safetensors         "global" (N, D) float32, written when every part is done
//   part-<first view>.safetensors  for views [first, first + n): "counts" (n) int64,
//                              "keypoints" (T, 2) float32, "scores" (T) float32,
//                              "descriptors" (T, C) float32 or float16, "global" (n, D) float32
// Every file carries the fingerprint in its safetensors metadata. A build writes parts atomically
// one by one, so an interrupted build resumes at the first missing part; a part made by another
// model (fingerprint mismatch) is an error, never silently mixed in.
#pragma once

#include <ATen/core/Tensor.h>

#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

namespace rim::weights {
class MappedFile;
}

namespace rim::retrieval {

// What produced an index: refused at load when it differs from the model in use.
struct IndexIdentity {
  std::string backend;      // "sift", "separate", "rim"
  std::string fingerprint;  // hash of the model weights + preprocessing config
  std::string config;       // human-readable config (JSON) of the model / backend
};

// A view the index was built from (index.json "views"): its id and image with the image's size,
// modification time and content hash, so that an index is refused when views.csv was reordered
// or edited, or an image changed after `rim index` (localize/build_index.h CheckIndexViews).
struct IndexedView {
  std::string id;
  std::string image;   // relative to the database folder
  uint64_t bytes = 0;  // image file size
  int64_t mtime_ns =
      0;             // image modification time (a copied database has new ones: the hash decides)
  std::string hash;  // FileFingerprint hash of the image
};

// One view's cached local features; views of the mapped file (read-only, zero-copy).
struct ViewFeatures {
  at::Tensor keypoints;    // (n, 2) float32 image coordinates of the reference view
  at::Tensor scores;       // (n,) float32 detector scores
  at::Tensor descriptors;  // (n, C) float32 or float16
};

// Features of a batch of views, as the index writer takes them.
struct PartData {
  std::vector<ViewFeatures> views;
  std::vector<at::Tensor> globals;  // (D,) per view; may be undefined when the backend has none
};

// A safetensors file mapped into memory whose tensors alias the mapping (no copy). The mapping
// lives as long as any tensor taken from it.
class MappedTensors {
 public:
  static MappedTensors Open(const std::string& path);
  const at::Tensor& At(const std::string& name) const;
  bool Contains(const std::string& name) const { return tensors_.count(name) > 0; }
  const std::map<std::string, std::string>& metadata() const { return metadata_; }

 private:
  std::shared_ptr<weights::MappedFile> file_;
  std::map<std::string, at::Tensor> tensors_;
  std::map<std::string, std::string> metadata_;
  std::string path_;
};

class IndexWriter {
 public:
  // Prepares `dir` for an index of `num_views` views in parts of `part_size` views. When the
  // folder already holds an index of another identity, throws unless `overwrite`.
  // `views` (when given, one per view) are recorded in index.json and, as one hash, in every part:
  // parts of a build over other views (rows reordered, an image changed) are not resumed.
  IndexWriter(const std::string& dir, const IndexIdentity& identity, int64_t num_views,
              int64_t part_size, bool overwrite = false, std::vector<IndexedView> views = {});
  int64_t num_parts() const { return (num_views_ + part_size_ - 1) / part_size_; }
  int64_t part_size() const { return part_size_; }
  // Views [first, end) of part p.
  int64_t PartBegin(int64_t p) const { return p * part_size_; }
  int64_t PartEnd(int64_t p) const { return std::min(num_views_, (p + 1) * part_size_); }
  // True when part p is on disk with this identity (a resumed build skips it).
  bool HasPart(int64_t p) const;
  void WritePart(int64_t p, const PartData& data, bool half_descriptors) const;
  // Writes global.safetensors and index.json once every part exists.
  void Finish() const;

 private:
  std::string dir_;
  IndexIdentity identity_;
  int64_t num_views_;
  int64_t part_size_;
  std::vector<IndexedView> views_;
  std::string views_hash_;  // "" without views
};

class DatabaseIndex {
 public:
  // Opens (maps) an index. When `expected` has a non-empty fingerprint, an index built by another
  // model is refused with an error naming both. Throws when the index is incomplete.
  static DatabaseIndex Open(const std::string& dir, const IndexIdentity& expected = {});
  static bool Exists(const std::string& dir);

  int64_t size() const { return num_views_; }
  const IndexIdentity& identity() const { return identity_; }
  const std::string& dir() const { return dir_; }
  // The views it was built from; empty for an index made before they were recorded.
  const std::vector<IndexedView>& views() const { return views_; }
  bool has_global() const { return global_.defined(); }
  const at::Tensor& global() const { return global_; }  // (N, D) float32, mapped
  ViewFeatures View(int64_t i) const;                   // zero-copy slices

 private:
  IndexIdentity identity_;
  std::string dir_;
  std::vector<IndexedView> views_;
  int64_t num_views_ = 0;
  at::Tensor global_;
  std::vector<MappedTensors> parts_;
  std::vector<int64_t> part_first_;            // first view of each part
  std::vector<std::vector<int64_t>> offsets_;  // per part: cumulative keypoint counts (n + 1)
};

// 64-bit FNV-1a over bytes, as 16 hex digits (fingerprints of weights and configs).
std::string Fingerprint(const std::string& bytes);
// Fingerprint of tensors (names, dtypes, shapes and contents) plus a config string.
std::string FingerprintTensors(const std::vector<std::pair<std::string, at::Tensor>>& tensors,
                               const std::string& config);

}  // namespace rim::retrieval
