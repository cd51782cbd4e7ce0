#include "mining/gallery.h"

#include <filesystem>

#include "data/core/check.h"
#include "data/db/database.h"
#include "data/db/queries.h"

namespace rim::mining {
namespace fs = std::filesystem;

Gallery QueryImages(const std::string& csv) {
  Gallery g;
  const std::string dir = fs::path(csv).parent_path().string();
  for (const QueryRow& q : ReadQueriesCsv(csv)) {
    RIM_CHECK(q.ecef_from_cam.has_value())
        << csv << ": query " << q.id << " has no ground-truth pose";
    g.images.push_back((fs::path(dir) / q.image).string());
    g.positions.push_back(q.ecef_from_cam->translation);
  }
  return g;
}

Gallery DbImages(const std::vector<std::string>& dirs) {
  Gallery g;
  for (const auto& dir : dirs) {
    ReferenceDb db = ReferenceDb::Open(dir);
    for (const ViewRow& v : db.views()) {
      g.images.push_back(db.Path(v.image));
      g.positions.push_back(v.ecef_from_cam.translation);
    }
  }
  return g;
}

}  // namespace rim::mining
