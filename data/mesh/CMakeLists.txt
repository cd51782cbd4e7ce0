# Meshes in an area's local ENU frame: assimp loading (OBJ/MTL, PLY, glTF/GLB), OBJ export, and the
# procedural synthetic world (the embedded default scene). No torch.
rim_add_library(NAME rim_mesh NO_TORCH
  SRCS mesh.cc load.cc world.cc
  PUBLIC_LINK rim_geo
  PRIVATE_LINK assimp::assimp opencv_core opencv_imgproc opencv_imgcodecs spdlog::spdlog nlohmann_json::nlohmann_json)
