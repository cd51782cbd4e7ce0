# libFuzzer targets (RIM_BUILD_FUZZERS=ON, clang only; never part of the normal g++ build).
# The readers' sources are compiled into the fuzzer with coverage and AddressSanitizer.
if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
  message(FATAL_ERROR "RIM_BUILD_FUZZERS needs clang (-DCMAKE_CXX_COMPILER=clang++)")
endif()
set(weights "${PROJECT_SOURCE_DIR}/infer/weights")
add_executable(checkpoint_fuzzer checkpoint_fuzzer.cc
  ${weights}/tensor_map.cc ${weights}/mapped_file.cc ${weights}/safetensors.cc ${weights}/zip_archive.cc
  ${weights}/restricted_unpickler.cc ${weights}/pytorch_checkpoint.cc)
target_include_directories(checkpoint_fuzzer PRIVATE "${PROJECT_SOURCE_DIR}")
target_compile_options(checkpoint_fuzzer PRIVATE -g -O1 -fsanitize=fuzzer,address)
target_link_options(checkpoint_fuzzer PRIVATE -fsanitize=fuzzer,address)
target_link_libraries(checkpoint_fuzzer PRIVATE rim_core rim_torch)

# The coordinate-map and views.csv readers (issue 17), with their own seeds in fuzz/driver.cc's
# --write-seeds from the normal build: build/tests/robustness/coord_map_fuzz --write-seeds DIR.
set(db "${PROJECT_SOURCE_DIR}/data/db")
add_executable(coord_map_fuzzer coord_map_fuzzer.cc ${db}/coord_map.cc)
add_executable(views_csv_fuzzer views_csv_fuzzer.cc ${db}/csv.cc ${db}/database.cc ${db}/coord_map.cc)
target_link_libraries(coord_map_fuzzer PRIVATE rim_geo rim_core ZLIB::ZLIB)
target_link_libraries(views_csv_fuzzer PRIVATE rim_render rim_mesh rim_geo rim_core ZLIB::ZLIB opencv_core
  opencv_imgproc opencv_imgcodecs nlohmann_json::nlohmann_json)
foreach(t coord_map_fuzzer views_csv_fuzzer)
  target_include_directories(${t} PRIVATE "${PROJECT_SOURCE_DIR}")
  target_compile_options(${t} PRIVATE -g -O1 -fsanitize=fuzzer,address)
  target_link_options(${t} PRIVATE -fsanitize=fuzzer,address)
endforeach()

# The queries.csv / pairs-file readers (issue 30) and the 3D Tiles content reader (issue 34), the
# same targets the normal build runs under fuzz/driver.cc (ctest fuzz_manifest_csv,
# fuzz_tile_content).
add_executable(manifest_csv_fuzzer manifest_csv_fuzzer.cc ${db}/csv.cc ${db}/queries.cc ${db}/pairs.cc
  ${db}/correspondence.cc ${db}/database.cc ${db}/coord_map.cc)
target_link_libraries(manifest_csv_fuzzer PRIVATE rim_render rim_mesh rim_geo rim_core ZLIB::ZLIB
  opencv_core opencv_imgproc opencv_imgcodecs nlohmann_json::nlohmann_json)
set(tiles "${PROJECT_SOURCE_DIR}/data/tiles")
add_executable(tile_content_fuzzer tile_content_fuzzer.cc ${tiles}/content.cc ${tiles}/tileset.cc
  ${tiles}/writer.cc)
target_include_directories(tile_content_fuzzer SYSTEM PRIVATE ${RIM_TINYGLTF_INCLUDE_DIR})
target_link_libraries(tile_content_fuzzer PRIVATE rim_mesh rim_geo rim_core draco::draco opencv_core
  opencv_imgproc opencv_imgcodecs spdlog::spdlog nlohmann_json::nlohmann_json)
foreach(t manifest_csv_fuzzer tile_content_fuzzer)
  target_include_directories(${t} PRIVATE "${PROJECT_SOURCE_DIR}")
  target_compile_options(${t} PRIVATE -g -O1 -fsanitize=fuzzer,address)
  target_link_options(${t} PRIVATE -fsanitize=fuzzer,address)
endforeach()
