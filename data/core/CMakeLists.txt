rim_add_library(NAME rim_core NO_TORCH
  SRCS check.cc progress.cc fs.cc lock.cc paths.cc run_manifest.cc image_file.cc
  PUBLIC_LINK spdlog::spdlog fmt::fmt nlohmann_json::nlohmann_json)
# The code version a run manifest records (run_manifest.cc): the project version and the git
# revision at configure time.
execute_process(COMMAND git rev-parse --short=12 HEAD WORKING_DIRECTORY "${PROJECT_SOURCE_DIR}"
  OUTPUT_VARIABLE rim_git_revision OUTPUT_STRIP_TRAILING_WHITESPACE ERROR_QUIET)
if(NOT rim_git_revision)
  set(rim_git_revision "no git")
endif()
set_source_files_properties(run_manifest.cc PROPERTIES COMPILE_DEFINITIONS
  "RIM_VERSION_STR=\"${PROJECT_VERSION}\";RIM_GIT_REVISION_STR=\"${rim_git_revision}\"")
