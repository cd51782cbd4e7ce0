#include "infer/localize/build_index.h"

#include <torch/torch.h>

#include <spdlog/spdlog.h>
#include <sys/stat.h>

#include <cerrno>
#include <chrono>
#include <cstring>
#include <mutex>
#include <unordered_map>

#include "data/core/check.h"
#include "data/core/progress.h"
#include "data/core/run_manifest.h"
#include "infer/core/image.h"

namespace rim::localize {

void IndexOptions::Check() const {
  RIM_CHECK(part_size > 0) << "index part size must be positive, got " << part_size;
}

std::string DefaultIndexDir(const std::string& database_dir, const std::string& backend) {
  return database_dir + "/index-" + backend;
}

namespace {

struct FileStamp {
  uint64_t bytes = 0;
  int64_t mtime_ns = 0;
};

FileStamp Stamp(const std::string& path) {
  struct stat st;
  RIM_CHECK(::stat(path.c_str(), &st) == 0)
      << "cannot stat '" << path << "': " << std::strerror(errno);
  return {static_cast<uint64_t>(st.st_size),
          static_cast<int64_t>(st.st_mtim.tv_sec) * 1000000000 + st.st_mtim.tv_nsec};
}

// The content hash of every image this process has hashed, with the size and modification time
// it had then: an index check hashes each image once per process (and again only when its stamp
// changed, or when asked to compare every hash).
struct HashedStamp {
  FileStamp stamp;
  std::string hash;
};
std::mutex hashed_mutex;
std::unordered_map<std::string, HashedStamp> hashed;

std::string ContentHash(const std::string& path, const FileStamp& st, bool again) {
  {
    const std::lock_guard<std::mutex> guard(hashed_mutex);
    const auto it = hashed.find(path);
    if (!again && it != hashed.end() && it->second.stamp.bytes == st.bytes &&
        it->second.stamp.mtime_ns == st.mtime_ns)
      return it->second.hash;
  }
  std::string hash = FileFingerprint(path).at("hash").get<std::string>();
  const std::lock_guard<std::mutex> guard(hashed_mutex);
  hashed[path] = {st, hash};
  return hash;
}

}  // namespace

namespace {

std::vector<retrieval::IndexedView> IndexedViews(const ReferenceDb& db) {
  std::vector<retrieval::IndexedView> out;
  out.reserve(db.views().size());
  for (const ViewRow& row : db.views()) {
    const std::string path = db.Path(row.image);
    const FileStamp st = Stamp(path);
    out.push_back({row.id, row.image, st.bytes, st.mtime_ns, ContentHash(path, st, true)});
  }
  return out;
}

}  // namespace

void CheckIndexViews(const retrieval::DatabaseIndex& index, const ReferenceDb& db,
                     bool compare_hashes) {
  const auto& views = db.views();
  RIM_CHECK(index.size() == static_cast<int64_t>(views.size()))
      << "index " << index.dir() << " holds " << index.size() << " views but the database "
      << db.Path("views.csv") << " has " << views.size()
      << "; rebuild it with `rim index --overwrite`";
  if (index.views().empty()) {
    spdlog::warn(
        "index {} was built before indexes recorded their views: it cannot be checked against {}; "
        "rebuild it with `rim index --overwrite`",
        index.dir(), db.Path("views.csv"));
    return;
  }
  for (size_t i = 0; i < views.size(); ++i) {
    const retrieval::IndexedView& was = index.views()[i];
    const ViewRow& row = views[i];
    RIM_CHECK(was.id == row.id)
        << "index " << index.dir() << " was built from other views: row " << i + 2 << " of "
        << db.Path("views.csv") << " is view " << row.id << " but the index has " << was.id
        << " there (views.csv reordered or edited?); rebuild it with `rim index --overwrite`";
    RIM_CHECK(was.image == row.image)
        << "index " << index.dir() << ": view " << row.id << " now has the image '" << row.image
        << "', the index was built from '" << was.image
        << "'; rebuild it with `rim index --overwrite`";
    const std::string path = db.Path(row.image);
    const FileStamp st = Stamp(path);
    // Size and time alone miss bytes changed in place with both kept (`touch -r`): the content
    // hash decides, computed once per process for each image (and again when asked).
    const bool same = st.bytes == was.bytes && ContentHash(path, st, compare_hashes) == was.hash;
    RIM_CHECK(same) << "index " << index.dir() << ": the image '" << path << "' of view " << row.id
                    << " changed after the index was built (" << was.bytes << " -> " << st.bytes
                    << " bytes" << (st.bytes == was.bytes ? ", other contents" : "")
                    << "); rebuild it with `rim index --overwrite`";
  }
}

IndexReport BuildIndex(const ReferenceDb& db, FeatureBackend& backend,
                       const IndexOptions& options) {
  options.Check();
  const auto start = std::chrono::steady_clock::now();
  const retrieval::IndexIdentity identity = backend.Identity();
  IndexReport report;
  report.dir = options.out;
  report.views = static_cast<int64_t>(db.views().size());
  retrieval::IndexWriter writer(options.out, identity, report.views, options.part_size,
                                options.overwrite, IndexedViews(db));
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
          << "index: view " << row.id << ": image '" << db.Path(row.image) << "' is " << rgb.size(2)
          << "x" << rgb.size(1) << " but views.csv declares " << row.camera.width << "x"
          << row.camera.height;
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
