# Reading reference databases and query sets (manifests, coordinate maps, importers, ground-truth
# correspondences and pairs): geometry only, what the onboard localizer links. Building them is
# data/dbbuild. No torch.
rim_add_library(NAME rim_db NO_TORCH
  SRCS csv.cc coord_map.cc correspondence.cc database.cc pairs.cc queries.cc
  PUBLIC_LINK rim_geo
  PRIVATE_LINK ZLIB::ZLIB opencv_core opencv_imgproc opencv_imgcodecs nlohmann_json::nlohmann_json)
