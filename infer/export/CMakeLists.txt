# The frozen TorchScript inference graph of the RIM model (`rim export`) and its loader.
rim_add_library(NAME rim_export
  SRCS exported_rim.cc
  PUBLIC_LINK rim_nets
  PRIVATE_LINK spdlog::spdlog)
target_compile_definitions(rim_export PRIVATE RIM_VERSION_STR="${PROJECT_VERSION}")
rim_add_library(NAME rim_export_commands
  SRCS commands.cc
  PUBLIC_LINK rim_export CLI11::CLI11
  PRIVATE_LINK spdlog::spdlog)
rim_add_commands(TARGET rim_export_commands HEADER infer/export/commands.h
                 FUNCTION rim::AddExportCommands)
