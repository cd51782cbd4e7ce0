#pragma once
#include <CLI/App.hpp>

#include "data/core/global_options.h"

namespace rim {
// `rim train teacher`: DeDoDe-G descriptor + detector on rendered correspondences
// (train/teacher.h). Registered after AddTrainCommands, under its `train` subcommand.
void AddTeacherCommands(CLI::App& app, const GlobalOptions& global);
}  // namespace rim
