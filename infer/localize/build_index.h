// `rim index`: the cached database tuples of Section 3.5 (global descriptor, keypoints, local
// descriptors of every reference view), computed once per database with the backend that will
// localize against them, written in parts (resumable) and loaded by memory mapping
// (retrieval/index.h).
#pragma once

#include <cstdint>
#include <string>

#include "data/db/database.h"
#include "infer/localize/features.h"
#include "infer/retrieval/index.h"

namespace rim::localize {

struct IndexOptions {
  std::string out;                // index folder; empty: <database>/index-<backend>
  int64_t part_size = 256;        // views per part file (the unit of resumption)
  bool half_descriptors = false;  // store local descriptors as float16 (half the bytes)
  bool overwrite = false;         // replace an index made by another model
  bool progress = true;
  void Check() const;
};

struct IndexReport {
  int64_t views = 0;
  int64_t parts_written = 0;
  int64_t parts_resumed = 0;
  int64_t keypoints = 0;  // over the views computed in this run
  double seconds = 0;
  std::string dir;
};

std::string DefaultIndexDir(const std::string& database_dir, const std::string& backend);

// Refuses an index built from other views than `db` holds now: another count, another id at a
// row (views.csv reordered or edited), or an image whose content changed since `rim index` (its
// size, or its content hash: computed once per process for each image and reused while its size
// and modification time stay; with `compare_hashes`, `--verify-index`, every image is hashed
// again). An index made before views were recorded is accepted with a warning.
void CheckIndexViews(const retrieval::DatabaseIndex& index, const ReferenceDb& db,
                     bool compare_hashes = false);

// Throws rim::Error naming the view when one of its images cannot be read (an index must be
// complete: a view without features would silently never be retrieved).
IndexReport BuildIndex(const ReferenceDb& db, FeatureBackend& backend, const IndexOptions& options);

}  // namespace rim::localize
