# Third-party dependencies, all from Debian packages (see scripts/setup).
find_package(Threads REQUIRED)
find_package(spdlog REQUIRED)
find_package(fmt REQUIRED)
find_package(nlohmann_json 3 REQUIRED)
find_package(CLI11 REQUIRED)
find_package(Eigen3 3.3 REQUIRED NO_MODULE)

# LibTorch: Debian's libtorch-dev (CPU) or a CUDA build passed through CMAKE_PREFIX_PATH.
find_package(Torch REQUIRED)
# TorchConfig appends its flags to CMAKE_CXX_FLAGS for everything; keep them on torch targets only.
if(TORCH_CXX_FLAGS)
  string(REPLACE "${TORCH_CXX_FLAGS}" "" CMAKE_CXX_FLAGS "${CMAKE_CXX_FLAGS}")
endif()
add_library(rim_torch INTERFACE)
target_link_libraries(rim_torch INTERFACE ${TORCH_LIBRARIES})
target_compile_options(rim_torch INTERFACE ${TORCH_CXX_FLAGS})
if(TARGET torch_cuda OR TARGET c10_cuda)
  set(RIM_TORCH_HAS_CUDA ON)
  target_compile_definitions(rim_torch INTERFACE RIM_TORCH_HAS_CUDA=1)
endif()
message(STATUS "LibTorch ${Torch_VERSION} from ${Torch_DIR} (CUDA: ${RIM_TORCH_HAS_CUDA})")

find_package(OpenCV REQUIRED COMPONENTS core imgproc imgcodecs calib3d features2d)
# Debian ships GeographicLib's find module outside CMake's default module path.
list(APPEND CMAKE_MODULE_PATH /usr/share/cmake/geographiclib /usr/share/cmake/GeographicLib)
find_package(GeographicLib REQUIRED)
if(NOT TARGET GeographicLib::GeographicLib)
  add_library(GeographicLib::GeographicLib INTERFACE IMPORTED)
  set_target_properties(GeographicLib::GeographicLib PROPERTIES
    INTERFACE_LINK_LIBRARIES "${GeographicLib_LIBRARIES}"
    INTERFACE_INCLUDE_DIRECTORIES "${GeographicLib_INCLUDE_DIRS}")
endif()
find_package(ZLIB REQUIRED)
find_package(embree 3 REQUIRED)
find_package(assimp REQUIRED)
# 3D Tiles contents: glTF through tinygltf (Debian's libtinygltf-dev, one header), Draco meshes
# through libdraco (libdraco-dev).
find_package(draco CONFIG REQUIRED)
find_path(RIM_TINYGLTF_INCLUDE_DIR tiny_gltf.h REQUIRED)
# FAISS (Debian's libfaiss-dev, static) for the approximate retrieval index; optional: without it
# `rim index --ann` and `rim localize --ann` report that the build lacks it.
find_package(OpenMP QUIET COMPONENTS CXX)
if(OpenMP_CXX_FOUND)
  find_package(faiss CONFIG QUIET)
endif()
set(RIM_HAVE_FAISS OFF)
if(TARGET faiss)
  set(RIM_HAVE_FAISS ON)
endif()
message(STATUS "RIM: FAISS approximate index: ${RIM_HAVE_FAISS}")
# libzip's CMake package in Debian 12 is broken (references missing tools): use pkg-config.
find_package(PkgConfig REQUIRED)
pkg_check_modules(LIBZIP IMPORTED_TARGET libzip)

if(RIM_BUILD_TESTS)
  find_package(GTest REQUIRED)
endif()

# Fast allocator for executables (large CPU tensors page-fault heavily under glibc malloc).
set(RIM_ALLOCATOR_LIB "")
if(RIM_USE_TCMALLOC)
  find_library(RIM_TCMALLOC_LIBRARY NAMES tcmalloc_minimal libtcmalloc_minimal.so.4)
  if(RIM_TCMALLOC_LIBRARY)
    set(RIM_ALLOCATOR_LIB ${RIM_TCMALLOC_LIBRARY})
    message(STATUS "Allocator: ${RIM_TCMALLOC_LIBRARY}")
  else()
    message(WARNING "tcmalloc_minimal not found: executables use glibc malloc (slower on big tensors)")
  endif()
endif()
