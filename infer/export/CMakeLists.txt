# The frozen TorchScript inference graph of the RIM model (`rim export`) and its loader.
rim_add_library(NAME rim_export
  SRCS exported_rim.cc
  PUBLIC_LINK rim_nets
  PRIVATE_LINK rim_retrieval spdlog::spdlog)
target_compile_definitions(rim_export PRIVATE RIM_VERSION_STR="${PROJECT_VERSION}")

# The ONNX writer (`rim export --format onnx`): Debian's libonnx-dev (the protobuf schema, the
# checker and shape inference, built with ONNX_ML in namespace onnx) and libprotobuf-dev.
# Optional: without them `--format onnx` is refused with a message naming the package.
find_path(RIM_ONNX_INCLUDE_DIR onnx/onnx_pb.h)
find_library(RIM_ONNX_LIBRARY NAMES onnx)
find_library(RIM_ONNX_PROTO_LIBRARY NAMES onnx_proto)
find_package(Protobuf QUIET)
set(RIM_HAVE_ONNX OFF)
if(RIM_ONNX_INCLUDE_DIR AND RIM_ONNX_LIBRARY AND RIM_ONNX_PROTO_LIBRARY AND Protobuf_FOUND)
  set(RIM_HAVE_ONNX ON)
endif()
message(STATUS "RIM: ONNX export (libonnx-dev): ${RIM_HAVE_ONNX}")
set(RIM_HAVE_ONNX ${RIM_HAVE_ONNX} PARENT_SCOPE)
if(RIM_HAVE_ONNX)
  rim_add_library(NAME rim_onnx_export
    SRCS onnx_graph.cc onnx_rim.cc
    PUBLIC_LINK rim_export
    PRIVATE_LINK ${RIM_ONNX_LIBRARY} ${RIM_ONNX_PROTO_LIBRARY} ${Protobuf_LIBRARIES})
  target_include_directories(rim_onnx_export PRIVATE ${RIM_ONNX_INCLUDE_DIR} ${Protobuf_INCLUDE_DIRS})
  # How Debian built libonnx (the -ml schema, namespace onnx); only the writer's own sources see it.
  set_source_files_properties(onnx_graph.cc PROPERTIES
    COMPILE_DEFINITIONS "ONNX_ML=1;ONNX_NAMESPACE=onnx" SKIP_PRECOMPILE_HEADERS ON)
  target_compile_definitions(rim_onnx_export PRIVATE RIM_VERSION_STR="${PROJECT_VERSION}")
endif()

# rim_localize: the calibration a carried confidence is checked against (confidence.h).
rim_add_library(NAME rim_export_commands
  SRCS commands.cc
  PUBLIC_LINK rim_export CLI11::CLI11
  PRIVATE_LINK rim_localize spdlog::spdlog)
if(RIM_HAVE_ONNX)
  target_link_libraries(rim_export_commands PUBLIC rim_onnx_export)
  target_compile_definitions(rim_export_commands PUBLIC RIM_HAVE_ONNX=1)
endif()
rim_add_commands(TARGET rim_export_commands HEADER infer/export/commands.h
                 FUNCTION rim::AddExportCommands)
