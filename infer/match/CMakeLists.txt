# Descriptor matchers: dual-softmax (DeDoDe) and mutual nearest neighbours.
# The dual softmax's CPU kernels are built per ISA (AVX-512, AVX2) in a torch-free library with
# no precompiled header, so their instruction-set flags reach nothing else; the CPU picks one at
# run time.
set(rim_simd_srcs "")
set(rim_simd 0)
if(CMAKE_SYSTEM_PROCESSOR MATCHES "x86_64|AMD64" AND CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  set(rim_simd_srcs dual_softmax_avx512.cc dual_softmax_avx2.cc)
  set(rim_simd 1)
  set_source_files_properties(dual_softmax_avx512.cc PROPERTIES
    COMPILE_OPTIONS "-mavx512f;-mavx512dq;-mavx512bw;-mfma;-ffp-contract=off;-Wno-uninitialized;-Wno-maybe-uninitialized")  # GCC 12 warns falsely on its reduce intrinsics
  set_source_files_properties(dual_softmax_avx2.cc PROPERTIES
    COMPILE_OPTIONS "-mavx2;-mfma;-ffp-contract=off")
endif()
rim_add_library(NAME rim_match_kernels NO_TORCH
  SRCS dual_softmax_kernels.cc ${rim_simd_srcs})
target_compile_definitions(rim_match_kernels PRIVATE RIM_DUAL_SOFTMAX_SIMD=${rim_simd})
rim_add_library(NAME rim_match
  SRCS matchers.cc
  PUBLIC_LINK rim_infer_core
  PRIVATE_LINK rim_match_kernels)
# `rim match`: two images, a chosen detector/descriptor, matches as CSV/JSON + a picture.
rim_add_library(NAME rim_match_commands
  SRCS pair_match.cc commands.cc
  PUBLIC_LINK rim_match rim_nets CLI11::CLI11
  PRIVATE_LINK spdlog::spdlog opencv_core opencv_imgproc opencv_imgcodecs)
rim_add_commands(TARGET rim_match_commands HEADER infer/match/commands.h
                 FUNCTION rim::AddMatchCommands)
