# One-shot offline hard-negative mining (hard_negatives.h) and the anchors and gallery it indexes
# (gallery.h).
rim_add_library(NAME rim_mining
  SRCS hard_negatives.cc gallery.cc
  PUBLIC_LINK rim_infer_core Eigen3::Eigen
  PRIVATE_LINK rim_db)
# `rim mine`: encodes the anchors and the gallery with the Stage-1 model through the retriever's
# token cache (train/retriever.h), so this commands library, and only it, links rim_train.
rim_add_library(NAME rim_mining_commands
  SRCS commands.cc
  PUBLIC_LINK rim_mining CLI11::CLI11
  PRIVATE_LINK rim_train rim_db nlohmann_json::nlohmann_json)
rim_add_commands(TARGET rim_mining_commands HEADER mining/commands.h FUNCTION rim::AddMiningCommands)
