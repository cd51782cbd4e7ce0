#include "infer/localize/build_index.h"

#include <torch/torch.h>

#include <chrono>

#include "data/core/check.h"
#include "data/core/progress.h"
#include "infer/core/image.h"

namespace rim::localize {

void IndexOptions::Check() const {
  RIM_CHECK(part_size > 0) << "index part size must be positive, got " << part_size;
}

std::string DefaultIndexDir(const std::string& database_dir, const std::string& backend) {
  return database_dir + "/index-" + backend;
}

IndexReport BuildIndex(const ReferenceDb& db, FeatureBackend& backend, const IndexOptions& options) {
  options.Check();
  const auto start = std::chrono::steady_clock::now();
  const retrieval::IndexIdentity identity = backend.Identity();
  IndexReport report;
  report.dir = options.out;
  report.views = static_cast<int64_t>(db.views().size());
  retrieval::IndexWriter writer(options.out, identity, report.views, options.part_size, options.overwrite);
  ProgressBar bar("index " + identity.backend, report.views, options.progress);
  for (int64_t p = 0; p < writer.num_parts(); ++p) {
    const int64_t b = writer.PartBegin(p), e = writer.PartEnd(p);
    if (writer.HasPart(p)) {
      ++report.parts_resumed;
      bar.Update(e - b, "resumed");
      continue;
    }
    retrieval::PartData part;
    for (int64_t v = b; v < e; ++v) {
      const ViewRow& row = db.views()[v];
      at::Tensor rgb;
      try {
        rgb = ReadImageRgb(db.Path(row.image));
      } catch (const Error& err) {
        RIM_FAIL() << "index: view " << row.id << ": " << err.what();
      }
      // The manifest's intrinsics (and so the coordinate map) belong to the declared size.
      RIM_CHECK(rgb.size(2) == row.camera.width && rgb.size(1) == row.camera.height)
          << "index: view " << row.id << ": image '" << db.Path(row.image) << "' is " << rgb.size(2) << "x"
          << rgb.size(1) << " but views.csv declares " << row.camera.width << "x" << row.camera.height;
      ImageFeatures f = backend.Extract(rgb);
      report.keypoints += f.keypoints.size(0);
      part.views.push_back({f.keypoints, f.scores, f.descriptors});
      part.globals.push_back(f.global);
      bar.Update(1);
    }
    writer.WritePart(p, part, options.half_descriptors);
    ++report.parts_written;
  }
  writer.Finish();
  bar.Finish();
  report.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return report;
}

}  // namespace rim::localize
