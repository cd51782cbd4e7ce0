# Networks: DINOv2, SALAD, VGG streams, DeDoDe, the RIM model. Every .cc in this folder is part of
# rim_nets (so several people can add networks without editing this file).
file(GLOB nets_srcs CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/*.cc")
if(NOT nets_srcs)
  return()
endif()
rim_add_library(NAME rim_nets
  SRCS ${nets_srcs}
  PUBLIC_LINK rim_weights rim_infer_core)
if(EXISTS "${CMAKE_CURRENT_SOURCE_DIR}/commands.h")
  rim_add_commands(TARGET rim_nets HEADER infer/nets/commands.h FUNCTION rim::AddNetsCommands)
endif()
