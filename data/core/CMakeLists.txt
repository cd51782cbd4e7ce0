rim_add_library(NAME rim_core NO_TORCH
  SRCS check.cc progress.cc fs.cc
  PUBLIC_LINK spdlog::spdlog fmt::fmt nlohmann_json::nlohmann_json)
