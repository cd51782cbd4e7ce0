# RIM (Retrieval-In-Matching) — training, distillation and export framework in C++.
cmake_minimum_required(VERSION 3.18)
project(rim LANGUAGES C CXX VERSION 0.1.0)

if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()
set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)

option(RIM_BUILD_TESTS "Build the GoogleTest suites" ON)
option(RIM_BUILD_FUZZERS "Build libFuzzer targets (needs clang)" OFF)
option(RIM_USE_TCMALLOC "Link tcmalloc_minimal into executables" ON)
option(RIM_WERROR "Treat warnings (-Wall -Wextra -Wshadow) as errors (CI: scripts/test)" OFF)
set(RIM_SANITIZE "" CACHE STRING
    "Sanitizers for every target, e.g. address,undefined (scripts/sanitize; implies no tcmalloc)")
if(RIM_SANITIZE)
  add_compile_options(-fsanitize=${RIM_SANITIZE} -fno-sanitize-recover=all -fno-omit-frame-pointer)
  add_link_options(-fsanitize=${RIM_SANITIZE})
  set(RIM_USE_TCMALLOC OFF CACHE BOOL "" FORCE)  # ASan brings its own allocator
endif()

find_program(CCACHE_PROGRAM ccache)
if(CCACHE_PROGRAM)
  # Without this sloppiness ccache refuses every compile that uses the precompiled header (most
  # of ours); base_dir lets build folders at other paths share cache entries.
  set(rim_ccache ${CMAKE_COMMAND} -E env CCACHE_SLOPPINESS=pch_defines,time_macros,include_file_mtime,include_file_ctime
      CCACHE_BASEDIR=${CMAKE_SOURCE_DIR} ${CCACHE_PROGRAM})
  set(CMAKE_C_COMPILER_LAUNCHER ${rim_ccache})
  set(CMAKE_CXX_COMPILER_LAUNCHER ${rim_ccache})
endif()

list(APPEND CMAKE_MODULE_PATH "${CMAKE_CURRENT_SOURCE_DIR}/cmake")
include(RimHelpers)
include(RimDependencies)

if(RIM_BUILD_TESTS)
  enable_testing()
endif()

# Folders in dependency order (DESIGN.md): data/geo -> data/{mesh,render,db} -> infer -> losses
# -> mining -> train -> apps; data (its commands) after its sub-folders.
set(RIM_FOLDERS
  data/core data/geo data/mesh data/tiles data/render data/db data/dbbuild data/photos data
  infer/core infer/weights infer/nets infer/match infer/retrieval infer/verify infer/localize infer/export
  infer/eval infer/bench
  losses mining train train/bench apps)
foreach(folder IN LISTS RIM_FOLDERS)
  add_subdirectory(${folder})
endforeach()
if(RIM_BUILD_TESTS)
  add_subdirectory(tests)
  rim_add_torch_free_tests_target()
endif()
if(RIM_BUILD_FUZZERS)
  add_subdirectory(fuzz)
endif()

# What ships onboard (localize, export, verify and their commands) never reaches the offline code:
# training, losses, mining, or the builders of reference data (Embree renderer, assimp meshes).
rim_must_not_reach(
  TARGETS rim_verify rim_export rim_export_commands rim_localize rim_localize_commands
          rim_matching_commands rim_retrieval rim_db
  NOT_REACH rim_train rim_teacher rim_losses rim_mining rim_db_build rim_render rim_mesh rim_tiles embree
            assimp::assimp)
# Inference never reaches training (DESIGN.md: no arrow runs back).
rim_must_not_reach(
  TARGETS rim_infer_core rim_weights rim_nets rim_match rim_match_kernels rim_match_commands
          rim_eval rim_eval_commands rim_bench
  NOT_REACH rim_train rim_teacher rim_losses rim_mining rim_train_bench)
# data/ is the bottom: nothing of it (the torch-free rim-data included) reaches inference,
# losses, mining or training (NO_TORCH keeps torch out; this keeps out the torch-free libraries
# above it, verify and the match kernels, too).
set(rim_infer_libs rim_infer_core rim_weights rim_nets rim_match rim_match_kernels rim_retrieval
    rim_verify rim_localize rim_export rim_eval rim_bench)
set(rim_offline_libs rim_losses rim_mining rim_train rim_teacher)
rim_must_not_reach(
  TARGETS rim_core rim_geo rim_mesh rim_tiles rim_render rim_db rim_db_build rim_photos
          rim_data_commands rim-data
  NOT_REACH ${rim_infer_libs} ${rim_offline_libs})
# The losses reach neither mining nor training; mining (the library) does not reach training
# (`rim mine` encodes through the retriever's token cache: rim_mining_commands links rim_train).
rim_must_not_reach(TARGETS rim_losses NOT_REACH rim_mining rim_train rim_teacher)
rim_must_not_reach(TARGETS rim_mining NOT_REACH rim_train rim_teacher)
rim_check_layering()
