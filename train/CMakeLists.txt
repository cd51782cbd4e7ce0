rim_add_library(NAME rim_train
  SRCS common.cc loop.cc retriever.cc stages.cc distributed.cc distill.cc dropout.cc
  PUBLIC_LINK rim_nets rim_losses rim_eval rim_db rim_match
  PRIVATE_LINK spdlog::spdlog gloo opencv_calib3d)
rim_add_library(NAME rim_train_commands
  SRCS commands.cc
  PUBLIC_LINK rim_train rim_mining rim_bench CLI11::CLI11)
rim_add_commands(TARGET rim_train_commands HEADER train/commands.h FUNCTION rim::AddTrainCommands)

# Teacher training on rendered correspondences (train/teacher.h) and `rim train teacher`.
rim_add_library(NAME rim_teacher
  SRCS teacher.cc
  PUBLIC_LINK rim_train rim_match rim_db
  PRIVATE_LINK spdlog::spdlog opencv_core opencv_imgproc opencv_imgcodecs nlohmann_json::nlohmann_json)
rim_add_library(NAME rim_teacher_commands
  SRCS teacher_commands.cc
  PUBLIC_LINK rim_teacher CLI11::CLI11
  PRIVATE_LINK spdlog::spdlog)
rim_add_commands(TARGET rim_teacher_commands HEADER train/teacher_commands.h FUNCTION rim::AddTeacherCommands)
