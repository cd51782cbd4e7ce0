# Test mains, then one sub-folder per source folder.
include(GoogleTest)
add_library(rim_test_main STATIC main.cc test_util.cc)
target_include_directories(rim_test_main PUBLIC "${PROJECT_SOURCE_DIR}")
target_link_libraries(rim_test_main PUBLIC GTest::gtest rim_core)
target_compile_definitions(rim_test_main PRIVATE RIM_SOURCE_DIR_STR="${PROJECT_SOURCE_DIR}")

add_library(rim_test_torch OBJECT torch_env.cc)
target_link_libraries(rim_test_torch PUBLIC rim_test_main rim_infer_core)
target_precompile_headers(rim_test_torch REUSE_FROM rim_infer_core)

add_subdirectory(data)
add_subdirectory(infer)
add_subdirectory(losses)
add_subdirectory(mining)
add_subdirectory(train)
add_subdirectory(robustness)
add_subdirectory(parity)
add_subdirectory(pipeline)  # the demo pipeline end to end (ctest -L pipeline)
