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
