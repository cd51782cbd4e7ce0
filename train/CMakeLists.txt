rim_add_library(NAME rim_train
  SRCS retriever.cc
  PUBLIC_LINK rim_nets rim_losses rim_eval rim_db
  PRIVATE_LINK spdlog::spdlog)
rim_add_library(NAME rim_train_commands
  SRCS commands.cc
  PUBLIC_LINK rim_train rim_mining rim_bench CLI11::CLI11)
rim_add_commands(TARGET rim_train_commands HEADER train/commands.h FUNCTION rim::AddTrainCommands)
