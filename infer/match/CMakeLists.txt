# Descriptor matchers: dual-softmax (DeDoDe) and mutual nearest neighbours.
rim_add_library(NAME rim_match
  SRCS matchers.cc
  PUBLIC_LINK rim_infer_core)
if(TARGET rim_nets)
  rim_add_executable(NAME local_bench SRCS local_bench.cc LINK rim_match rim_nets)
endif()
# `rim match`: two images, a chosen detector/descriptor, matches as CSV/JSON + a picture.
if(TARGET rim_nets)
  rim_add_library(NAME rim_match_commands
    SRCS pair_match.cc commands.cc
    PUBLIC_LINK rim_match rim_nets CLI11::CLI11
    PRIVATE_LINK spdlog::spdlog opencv_core opencv_imgproc opencv_imgcodecs)
  rim_add_commands(TARGET rim_match_commands HEADER infer/match/commands.h
                   FUNCTION rim::AddMatchCommands)
endif()
