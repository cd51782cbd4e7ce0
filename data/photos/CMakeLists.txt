# Drone photos as a query set (photos.h): EXIF/XMP through libexiv2, which only this library
# links. No torch.
pkg_check_modules(EXIV2 REQUIRED IMPORTED_TARGET GLOBAL exiv2)
rim_add_library(NAME rim_photos NO_TORCH
  SRCS photos.cc
  PUBLIC_LINK rim_db rim_geo
  PRIVATE_LINK PkgConfig::EXIV2 GeographicLib::GeographicLib)
