# Issue 17: hostile and careless inputs (input, expected words in the error, nothing written).
rim_add_test(NAME rim_robustness_test NO_TORCH SRCS db_robustness_test.cc LINK rim_db_build opencv_core opencv_imgcodecs)
rim_add_test(NAME rim_robustness_lock_test NO_TORCH SRCS output_lock_test.cc LINK rim_data_commands rim_db_build)
rim_add_test(NAME rim_robustness_train_index_test SRCS train_index_test.cc
  LINK rim_train_commands rim_teacher_commands rim_localize_commands rim_data_commands rim_nets rim_localize rim_db opencv_core opencv_imgproc opencv_imgcodecs)
rim_add_test(NAME rim_robustness_values_test NO_TORCH SRCS input_values_test.cc
  second_round_data_test.cc
  LINK rim_data_commands rim_db rim_db_build rim_mesh opencv_core opencv_imgcodecs)
# Issue 30: outputs never touch inputs (every command), finite float options, logs on resume; the
# second round (second_round_*_test.cc): locks, values checked at their door, messages.
rim_add_test(NAME rim_robustness_outputs_test SRCS outputs_test.cc finite_options_test.cc
  resume_log_test.cc second_round_test.cc ${PROJECT_SOURCE_DIR}/tests/train/retriever_fixtures.cc
  LINK rim_data_commands rim_export_commands rim_localize_commands rim_match_commands rim_train_commands rim_teacher_commands
  rim_matching_commands rim_nets rim_weights opencv_core opencv_imgproc opencv_imgcodecs)

# Fuzz targets of the coordinate-map, views.csv, queries.csv and pairs-file readers
# (fuzz/*_fuzzer.cc), run in the normal
# build by fuzz/driver.cc: random mutations of their seeds for a bounded time under
# AddressSanitizer + UBSan (the readers' sources are compiled into the driver with them; plain
# add_executable: no tcmalloc, which ASan replaces). With clang, fuzz/CMakeLists.txt builds the same
# targets for libFuzzer. ctest: fuzz_coord_map + fuzz_views_csv + fuzz_manifest_csv, 25 s each
# (label fuzz).
set(RIM_FUZZ_SECONDS 25 CACHE STRING "seconds each reader fuzz test runs (ctest -L fuzz)")
set(fuzz_src "${PROJECT_SOURCE_DIR}/fuzz")
set(db_src "${PROJECT_SOURCE_DIR}/data/db")
set(fuzz_flags -fsanitize=address,undefined -fno-sanitize-recover=undefined -fno-omit-frame-pointer -g -O1)
add_executable(coord_map_fuzz ${fuzz_src}/driver.cc ${fuzz_src}/coord_map_fuzzer.cc ${db_src}/coord_map.cc)
add_executable(views_csv_fuzz ${fuzz_src}/driver.cc ${fuzz_src}/views_csv_fuzzer.cc ${db_src}/csv.cc
  ${db_src}/database.cc ${db_src}/coord_map.cc)
add_executable(manifest_csv_fuzz ${fuzz_src}/driver.cc ${fuzz_src}/manifest_csv_fuzzer.cc
  ${db_src}/csv.cc ${db_src}/queries.cc ${db_src}/pairs.cc ${db_src}/correspondence.cc
  ${db_src}/database.cc ${db_src}/coord_map.cc)
target_link_libraries(coord_map_fuzz PRIVATE rim_geo rim_core ZLIB::ZLIB)
target_link_libraries(views_csv_fuzz PRIVATE rim_render rim_mesh rim_geo rim_core ZLIB::ZLIB opencv_core opencv_imgproc
  opencv_imgcodecs nlohmann_json::nlohmann_json)
target_link_libraries(manifest_csv_fuzz PRIVATE rim_render rim_mesh rim_geo rim_core ZLIB::ZLIB opencv_core
  opencv_imgproc opencv_imgcodecs nlohmann_json::nlohmann_json)
foreach(t coord_map_fuzz views_csv_fuzz manifest_csv_fuzz)
  target_include_directories(${t} PRIVATE "${PROJECT_SOURCE_DIR}")
  target_compile_options(${t} PRIVATE ${fuzz_flags})
  target_link_options(${t} PRIVATE -fsanitize=address,undefined)
endforeach()
add_test(NAME fuzz_coord_map COMMAND coord_map_fuzz --seconds ${RIM_FUZZ_SECONDS})
add_test(NAME fuzz_views_csv COMMAND views_csv_fuzz --seconds ${RIM_FUZZ_SECONDS})
add_test(NAME fuzz_manifest_csv COMMAND manifest_csv_fuzz --seconds ${RIM_FUZZ_SECONDS})
set_tests_properties(fuzz_coord_map fuzz_views_csv fuzz_manifest_csv PROPERTIES LABELS fuzz TIMEOUT 120
  ENVIRONMENT "ASAN_OPTIONS=detect_leaks=0:abort_on_error=1;UBSAN_OPTIONS=print_stacktrace=1")
