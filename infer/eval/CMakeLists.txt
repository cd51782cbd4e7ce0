# Recall and localization metrics, the eval report, and its figures (gnuplot, plots.h).
rim_add_library(NAME rim_eval
  SRCS recall.cc localization.cc plots.cc bootstrap.cc
  PUBLIC_LINK rim_infer_core Eigen3::Eigen nlohmann_json::nlohmann_json
  PRIVATE_LINK spdlog::spdlog)

# `rim eval-retrieval`: retrievers compared over the same queries with paired bootstrap intervals.
rim_add_library(NAME rim_eval_commands
  SRCS commands.cc
  PUBLIC_LINK rim_eval rim_nets rim_db CLI11::CLI11
  PRIVATE_LINK spdlog::spdlog)
rim_add_commands(TARGET rim_eval_commands HEADER infer/eval/commands.h FUNCTION rim::AddEvalCommands)
