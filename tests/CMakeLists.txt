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

# The configure-time layering check fails when a rule is broken (a throw-away project).
add_test(NAME layering_rule_fails
  COMMAND ${CMAKE_COMMAND} -S "${CMAKE_CURRENT_SOURCE_DIR}/cmake/layering"
          -B "${CMAKE_CURRENT_BINARY_DIR}/layering_check" -DRIM_HELPERS=${PROJECT_SOURCE_DIR}/cmake/RimHelpers.cmake)
set_tests_properties(layering_rule_fails PROPERTIES LABELS torch_free
  # CMake wraps the message: any run of blanks and newlines between its words.
  PASS_REGULAR_EXPRESSION "onboard_lib[ \r\n]+must[ \r\n]+not[ \r\n]+reach[ \r\n]+forbidden_lib,[ \r\n]+but[ \r\n]+links[ \r\n]+it:[ \r\n]+onboard_lib[ \r\n]+->[ \r\n]+mid_lib[ \r\n]+->[ \r\n]+forbidden_lib")

# The documentation cannot drift: docs/commands.md lists exactly the subcommands that rim and
# rim-data print, README.md stays within 8 KB and every relative link resolves (scripts/check_docs).
add_test(NAME docs_check COMMAND bash ${PROJECT_SOURCE_DIR}/scripts/check_docs ${PROJECT_BINARY_DIR})
set_tests_properties(docs_check PROPERTIES LABELS docs)
