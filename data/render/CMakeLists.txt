# Embree 3 ray-cast renderer (RGB, depth, ECEF coordinate map), grid sampler, pose-near positives,
# shards. No torch.
rim_add_library(NAME rim_render NO_TORCH
  SRCS renderer.cc sampler.cc
  PUBLIC_LINK rim_mesh rim_geo
  PRIVATE_LINK embree Threads::Threads)
