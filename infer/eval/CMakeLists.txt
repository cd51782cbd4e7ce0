# Recall and localization metrics, the eval report, and its figures (gnuplot, plots.h).
rim_add_library(NAME rim_eval
  SRCS recall.cc localization.cc plots.cc bootstrap.cc
  PUBLIC_LINK rim_infer_core Eigen3::Eigen nlohmann_json::nlohmann_json
  PRIVATE_LINK spdlog::spdlog)
