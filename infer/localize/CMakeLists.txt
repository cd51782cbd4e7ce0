# Localization: local-feature backends (sift, separate, rim), the database index builder, the
# per-query pipeline (retrieval, matching, USAC re-ranking, PnP) and the index/localize/eval commands.
rim_add_library(NAME rim_localize
  SRCS features.cc rim_backend.cc build_index.cc localizer.cc run.cc matching_eval.cc confidence.cc
  PUBLIC_LINK rim_retrieval rim_verify rim_match rim_nets rim_eval rim_db rim_export
  PRIVATE_LINK opencv_core opencv_imgproc opencv_features2d opencv_calib3d opencv_imgcodecs nlohmann_json::nlohmann_json)
rim_add_library(NAME rim_localize_commands
  SRCS commands.cc backend_cli.cc
  PUBLIC_LINK rim_localize CLI11::CLI11
  PRIVATE_LINK spdlog::spdlog)
rim_add_commands(TARGET rim_localize_commands HEADER infer/localize/commands.h FUNCTION rim::AddLocalizeCommands)
rim_add_library(NAME rim_matching_commands
  SRCS matching_commands.cc
  PUBLIC_LINK rim_localize CLI11::CLI11
  PRIVATE_LINK rim_localize_commands spdlog::spdlog)
rim_add_commands(TARGET rim_matching_commands HEADER infer/localize/matching_commands.h FUNCTION rim::AddMatchingEvalCommands)
