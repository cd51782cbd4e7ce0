# 3D Tiles as a mesh source (tileset tree, level-of-detail selection, b3dm / glb / cmpt contents
# through tinygltf and libdraco) and the tileset writer of the synthetic world. No torch.
rim_add_library(NAME rim_tiles NO_TORCH
  SRCS tileset.cc content.cc writer.cc
  PUBLIC_LINK rim_mesh rim_geo
  PRIVATE_LINK draco::draco opencv_core opencv_imgproc opencv_imgcodecs spdlog::spdlog
               nlohmann_json::nlohmann_json)
target_include_directories(rim_tiles SYSTEM PRIVATE ${RIM_TINYGLTF_INCLUDE_DIR})
