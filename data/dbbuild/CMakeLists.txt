# Building reference databases and query sets (offline): rendering databases with the Embree
# renderer, merging shards, simulated flights. What they write is read with data/db. No torch.
rim_add_library(NAME rim_db_build NO_TORCH
  SRCS build.cc flight.cc
  PUBLIC_LINK rim_db rim_render rim_mesh rim_geo
  PRIVATE_LINK opencv_core opencv_imgproc opencv_imgcodecs)
