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
# -> mining -> train. A folder is added when it has a CMakeLists.txt, so parts can land one by one.
set(RIM_FOLDERS
  data/core data/geo data/mesh data/render data/db data/datasets
  infer/core infer/weights infer/nets infer/match infer/retrieval infer/verify infer/localize infer/export
  infer/eval infer/bench
  losses mining train apps tests)
if(NOT RIM_BUILD_TESTS)
  list(REMOVE_ITEM RIM_FOLDERS tests)
endif()
foreach(folder IN LISTS RIM_FOLDERS)
  if(EXISTS "${CMAKE_CURRENT_SOURCE_DIR}/${folder}/CMakeLists.txt")
    add_subdirectory(${folder})
  endif()
endforeach()
if(RIM_BUILD_FUZZERS)
  add_subdirectory(fuzz)
endif()
rim_check_layering()
