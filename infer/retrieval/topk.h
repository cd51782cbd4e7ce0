// Exact Top-K retrieval by inner product (Section 3.5 of the RIM paper: the query's global
// descriptor against every cached database descriptor, both L2-normalised, so the inner product
// is the cosine similarity).
//
// Memory is bounded: queries are processed `query_chunk` at a time and the database `db_chunk`
// rows at a time, each block's Top-K merged into a running Top-K, so the largest temporary is
// query_chunk x db_chunk scores however large the database is. The database may be a
// memory-mapped tensor (any float dtype; each block is converted to float32 on the fly).
#pragma once

#include <ATen/core/Tensor.h>

#include <cstdint>

namespace rim::retrieval {

struct TopKOptions {
  int64_t query_chunk = 256;  // queries per block
  int64_t db_chunk = 16384;   // database rows per block
  void Check() const;
};

struct TopK {
  at::Tensor indices;  // (Q, k) int64 database rows, best first
  at::Tensor scores;   // (Q, k) float32 inner products, non-increasing along each row
};

// queries (Q, D), database (N, D); k is clamped to N. Ties keep the lower database index first.
TopK TopKInnerProduct(const at::Tensor& queries, const at::Tensor& database, int64_t k,
                      const TopKOptions& options = {});

}  // namespace rim::retrieval
