rim_add_library(NAME rim_infer_core
  SRCS device.cc commands.cc cli.cc image.cc memory.cc precision.cc
  PUBLIC_LINK rim_core CLI11::CLI11
  PRIVATE_LINK ${CMAKE_DL_LIBS} opencv_core opencv_imgproc opencv_imgcodecs)
rim_add_commands(TARGET rim_infer_core HEADER infer/core/commands.h FUNCTION rim::AddCoreCommands)
