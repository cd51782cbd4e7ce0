# `rim` (and `rim-data`) subcommands for the data steps (data/commands.{h,cc}); the folder's
# libraries are its sub-folders, added before it (RIM_FOLDERS). No torch.
rim_add_library(NAME rim_data_commands NO_TORCH
  SRCS commands.cc
  PUBLIC_LINK rim_db_build CLI11::CLI11
  PRIVATE_LINK rim_photos rim_tiles opencv_core spdlog::spdlog)
rim_add_commands(TARGET rim_data_commands HEADER data/commands.h FUNCTION rim::AddDataCommands)
