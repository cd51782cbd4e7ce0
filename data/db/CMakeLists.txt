# Reading reference databases and query sets (manifests, coordinate maps, importers, ground-truth
# correspondences and pairs): geometry only, what the onboard localizer links. No torch.
rim_add_library(NAME rim_db NO_TORCH
  SRCS csv.cc coord_map.cc correspondence.cc database.cc pairs.cc queries.cc
  PUBLIC_LINK rim_geo
  PRIVATE_LINK ZLIB::ZLIB opencv_core opencv_imgproc opencv_imgcodecs nlohmann_json::nlohmann_json)

# Building them (offline): rendering databases with the Embree renderer, merging shards, simulated
# flights. No torch.
rim_add_library(NAME rim_db_build NO_TORCH
  SRCS build.cc flight.cc
  PUBLIC_LINK rim_db rim_render rim_mesh rim_geo
  PRIVATE_LINK opencv_core opencv_imgproc opencv_imgcodecs)

# Drone photos as a query set (photos.h): EXIF/XMP through libexiv2, which only this library
# links. No torch.
pkg_check_modules(EXIV2 REQUIRED IMPORTED_TARGET GLOBAL exiv2)
rim_add_library(NAME rim_photos NO_TORCH
  SRCS photos.cc
  PUBLIC_LINK rim_db rim_geo
  PRIVATE_LINK PkgConfig::EXIV2 GeographicLib::GeographicLib)

# `rim` subcommands for the data steps (data/commands.{h,cc}).
rim_add_library(NAME rim_data_commands NO_TORCH
  SRCS ${PROJECT_SOURCE_DIR}/data/commands.cc
  PUBLIC_LINK rim_db_build CLI11::CLI11
  PRIVATE_LINK rim_photos rim_tiles opencv_core spdlog::spdlog)
rim_add_commands(TARGET rim_data_commands HEADER data/commands.h FUNCTION rim::AddDataCommands)
