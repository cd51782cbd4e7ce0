# Geodesy (WGS84 geodetic / ECEF / local ENU), rigid poses, pinhole cameras, yaw-pitch-roll. No torch.
rim_add_library(NAME rim_geo NO_TORCH
  SRCS geodesy.cc camera.cc attitude.cc
  PUBLIC_LINK rim_core Eigen3::Eigen GeographicLib::GeographicLib)
