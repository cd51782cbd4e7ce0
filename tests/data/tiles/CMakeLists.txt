rim_add_test(NAME rim_tiles_test NO_TORCH SRCS tileset_test.cc LINK rim_tiles rim_render rim_mesh
  opencv_core opencv_imgcodecs)
rim_add_test(NAME rim_render_tiles_test NO_TORCH SRCS render_tiles_test.cc LINK rim_data_commands)

# Fuzz target of the tile content reader (fuzz/tile_content_fuzzer.cc), run by fuzz/driver.cc on
# random mutations of written tiles for a bounded time under AddressSanitizer and UBSan (as
# tests/robustness does for the other readers). ctest: fuzz_tile_content (label fuzz).
if(NOT DEFINED RIM_FUZZ_SECONDS)
  set(RIM_FUZZ_SECONDS 25 CACHE STRING "seconds each reader fuzz test runs (ctest -L fuzz)")
endif()
set(tiles_src "${PROJECT_SOURCE_DIR}/data/tiles")
add_executable(tile_content_fuzz ${PROJECT_SOURCE_DIR}/fuzz/driver.cc
  ${PROJECT_SOURCE_DIR}/fuzz/tile_content_fuzzer.cc ${tiles_src}/content.cc ${tiles_src}/tileset.cc
  ${tiles_src}/writer.cc)
target_include_directories(tile_content_fuzz PRIVATE "${PROJECT_SOURCE_DIR}")
target_include_directories(tile_content_fuzz SYSTEM PRIVATE ${RIM_TINYGLTF_INCLUDE_DIR})
target_link_libraries(tile_content_fuzz PRIVATE rim_mesh rim_geo rim_core draco::draco opencv_core
  opencv_imgproc opencv_imgcodecs spdlog::spdlog nlohmann_json::nlohmann_json)
target_compile_options(tile_content_fuzz PRIVATE -fsanitize=address,undefined
  -fno-sanitize-recover=undefined -fno-omit-frame-pointer -g -O1)
target_link_options(tile_content_fuzz PRIVATE -fsanitize=address,undefined)
add_test(NAME fuzz_tile_content COMMAND tile_content_fuzz --seconds ${RIM_FUZZ_SECONDS})
set_tests_properties(fuzz_tile_content PROPERTIES LABELS fuzz TIMEOUT 120
  ENVIRONMENT "ASAN_OPTIONS=detect_leaks=0:abort_on_error=1;UBSAN_OPTIONS=print_stacktrace=1")
