# Helper functions: one folder = one library (rim_add_library), tests (rim_add_test),
# executables (rim_add_executable), and a configure-time check of the layer order.
include(CMakeParseArguments)

set(RIM_PCH_TARGET "" CACHE INTERNAL "")
set_property(GLOBAL PROPERTY RIM_NO_TORCH_TARGETS "")

# The first torch-using target of each kind (library: -fPIC, executable: -fPIE) owns the
# precompiled header; all others of that kind reuse it.
function(_rim_use_pch target kind)
  get_property(owner GLOBAL PROPERTY RIM_PCH_OWNER_${kind})
  if(NOT owner)
    target_precompile_headers(${target} PRIVATE "${PROJECT_SOURCE_DIR}/cmake/rim_pch.h")
    set_property(GLOBAL PROPERTY RIM_PCH_OWNER_${kind} ${target})
  else()
    target_precompile_headers(${target} REUSE_FROM ${owner})
  endif()
endfunction()

# rim_add_library(NAME rim_x SRCS a.cc b.cc [PUBLIC_LINK ...] [PRIVATE_LINK ...] [NO_TORCH])
# NO_TORCH libraries may not link torch, directly or through their dependencies (checked at the end).
function(rim_add_library)
  cmake_parse_arguments(A "NO_TORCH" "NAME" "SRCS;PUBLIC_LINK;PRIVATE_LINK" ${ARGN})
  add_library(${A_NAME} STATIC ${A_SRCS})
  target_include_directories(${A_NAME} PUBLIC "${PROJECT_SOURCE_DIR}")
  target_link_libraries(${A_NAME} PUBLIC ${A_PUBLIC_LINK} PRIVATE ${A_PRIVATE_LINK})
  target_compile_options(${A_NAME} PRIVATE -Wall -Wextra -Wno-unused-parameter)
  if(A_NO_TORCH)
    set_property(GLOBAL APPEND PROPERTY RIM_NO_TORCH_TARGETS ${A_NAME})
  else()
    target_link_libraries(${A_NAME} PUBLIC rim_torch)
    _rim_use_pch(${A_NAME} LIB)
  endif()
endfunction()

# rim_add_executable(NAME x SRCS ... [LINK ...] [NO_TORCH])
function(rim_add_executable)
  cmake_parse_arguments(A "NO_TORCH" "NAME" "SRCS;LINK" ${ARGN})
  add_executable(${A_NAME} ${A_SRCS})
  target_link_libraries(${A_NAME} PRIVATE ${A_LINK} ${RIM_ALLOCATOR_LIB})
  target_compile_options(${A_NAME} PRIVATE -Wall -Wextra -Wno-unused-parameter)
  if(NOT A_NO_TORCH)
    target_link_libraries(${A_NAME} PRIVATE rim_torch)
    _rim_use_pch(${A_NAME} EXE)
  endif()
endfunction()

# rim_add_test(NAME x SRCS ... [LINK ...] [NO_TORCH] [LABELS ...] [PREFIX p.])
# One gtest executable; its tests are discovered when ctest runs (ctest -R <prefix> selects them).
function(rim_add_test)
  if(NOT RIM_BUILD_TESTS)
    return()
  endif()
  cmake_parse_arguments(A "NO_TORCH" "NAME;PREFIX" "SRCS;LINK;LABELS" ${ARGN})
  set(torch_flag "")
  if(A_NO_TORCH)
    set(torch_flag NO_TORCH)
  endif()
  set(test_libs rim_test_main)
  if(NOT A_NO_TORCH)
    list(APPEND test_libs rim_test_torch)
  endif()
  rim_add_executable(NAME ${A_NAME} SRCS ${A_SRCS} LINK ${A_LINK} ${test_libs} ${torch_flag})
  if(NOT A_PREFIX)
    set(A_PREFIX "${A_NAME}.")
  endif()
  gtest_discover_tests(${A_NAME}
    TEST_PREFIX "${A_PREFIX}"
    DISCOVERY_MODE PRE_TEST
    DISCOVERY_TIMEOUT 60
    PROPERTIES LABELS "${A_LABELS}"
      ENVIRONMENT "RIM_REFERENCE_DIR_DEFAULT=${PROJECT_SOURCE_DIR}/../shared/reference;RIM_SOURCE_DIR=${PROJECT_SOURCE_DIR}")
endfunction()

# Fails configuration when a NO_TORCH target reaches torch through its link graph.
function(_rim_collect_links target out)
  set(seen ${${out}})
  get_target_property(libs ${target} LINK_LIBRARIES)
  get_target_property(ilibs ${target} INTERFACE_LINK_LIBRARIES)
  foreach(lib IN LISTS libs ilibs)
    if(TARGET ${lib} AND NOT lib IN_LIST seen)
      list(APPEND seen ${lib})
      _rim_collect_links(${lib} seen)
    endif()
  endforeach()
  set(${out} ${seen} PARENT_SCOPE)
endfunction()

function(rim_check_layering)
  get_property(targets GLOBAL PROPERTY RIM_NO_TORCH_TARGETS)
  foreach(t IN LISTS targets)
    set(deps "")
    _rim_collect_links(${t} deps)
    if("rim_torch" IN_LIST deps OR "torch" IN_LIST deps OR "torch_cpu" IN_LIST deps)
      message(FATAL_ERROR "${t} is declared NO_TORCH but links torch (through: ${deps})")
    endif()
  endforeach()
endfunction()

# rim_add_commands(TARGET rim_x HEADER infer/x/commands.h FUNCTION rim::AddXCommands)
# Registers subcommands for the `rim` executable: apps/ links TARGET, includes HEADER and calls
# FUNCTION(CLI::App&, const rim::GlobalOptions&). No module edits apps/.
function(rim_add_commands)
  cmake_parse_arguments(A "" "TARGET;HEADER;FUNCTION" "" ${ARGN})
  set_property(GLOBAL APPEND PROPERTY RIM_COMMAND_TARGETS ${A_TARGET})
  set_property(GLOBAL APPEND PROPERTY RIM_COMMAND_HEADERS ${A_HEADER})
  set_property(GLOBAL APPEND PROPERTY RIM_COMMAND_FUNCTIONS ${A_FUNCTION})
endfunction()
