// Approximate Top-K retrieval for large reference databases (Section 3.5 of the RIM paper: "an
// approximate index such as FAISS when the database is large"): a FAISS HNSW graph over the
// database's global descriptors with the inner-product metric (the descriptors are L2-normalised,
// so it ranks by cosine like the exact TopKInnerProduct). Built once by `rim index --ann`, stored
// beside the index (ann-hnsw.faiss) and used by `rim localize/eval --ann`.
//
// Exact search stays the default: at the paper's 17,400 views it takes a few milliseconds; the
// graph pays off from a few hundred thousand views. `ef_search` trades recall for speed.
#pragma once

#include <ATen/core/Tensor.h>

#include <cstdint>
#include <memory>
#include <string>

#include "infer/retrieval/topk.h"

namespace rim::retrieval {

struct AnnOptions {
  int hnsw_m = 32;           // graph degree
  int ef_construction = 80;  // candidate list while building
  int ef_search = 128;       // candidate list while searching (>= k)
  void Check() const;
};

// True when this build links FAISS (Debian's libfaiss-dev).
bool AnnAvailable();

class AnnIndex {
 public:
  // database: (N, D) float (any float dtype; converted to float32). Throws rim::Error without
  // FAISS.
  static AnnIndex Build(const at::Tensor& database, const AnnOptions& options = {});
  // Reads a saved graph; throws rim::Error naming the file when it is unreadable, not a FAISS
  // index, or not of `expected_rows` x `expected_dim` (an index of another database).
  static AnnIndex Load(const std::string& path, int64_t expected_rows, int64_t expected_dim);
  // Writes atomically (a temporary file renamed into place).
  void Save(const std::string& path) const;

  // queries (Q, D) -> Top-k by inner product, best first (as TopKInnerProduct; k clamped to N).
  TopK Search(const at::Tensor& queries, int64_t k) const;
  void set_ef_search(int ef);

  int64_t size() const;
  int64_t dim() const;

 private:
  struct Impl;
  std::shared_ptr<Impl> impl_;
};

// <index dir>/ann-hnsw.faiss
std::string AnnPath(const std::string& index_dir);

}  // namespace rim::retrieval
