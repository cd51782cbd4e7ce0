# Test mains, then one sub-folder per source folder (tests/<folder>/CMakeLists.txt when present).
include(GoogleTest)
add_library(rim_test_main STATIC main.cc test_util.cc)
target_include_directories(rim_test_main PUBLIC "${PROJECT_SOURCE_DIR}")
target_link_libraries(rim_test_main PUBLIC GTest::gtest rim_core)
target_compile_definitions(rim_test_main PRIVATE RIM_SOURCE_DIR_STR="${PROJECT_SOURCE_DIR}")

if(TARGET rim_infer_core)
  add_library(rim_test_torch OBJECT torch_env.cc)
  target_link_libraries(rim_test_torch PUBLIC rim_test_main rim_infer_core)
  target_precompile_headers(rim_test_torch REUSE_FROM rim_infer_core)
endif()

# tests/<top>/CMakeLists.txt for each top-level source folder; each adds its own sub-folders.
foreach(folder core data infer losses mining train apps robustness)
  if(EXISTS "${CMAKE_CURRENT_SOURCE_DIR}/${folder}/CMakeLists.txt")
    add_subdirectory(${folder})
  endif()
endforeach()
add_subdirectory(parity)
if(TARGET rim)
  add_subdirectory(pipeline)  # the demo pipeline end to end (ctest -L pipeline)
endif()
