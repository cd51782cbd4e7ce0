# Networks: DINOv2, SALAD, VGG streams, DeDoDe, the RIM model.
rim_add_library(NAME rim_nets
  SRCS dinov2.cc salad.cc vpr_model.cc vgg.cc dedode.cc dedode_config.cc dedode_files.cc
       rim_student.cc rim_model.cc keypoints.cc encode.cc foundation.cc commands.cc
  PUBLIC_LINK rim_weights rim_infer_core)
rim_add_commands(TARGET rim_nets HEADER infer/nets/commands.h FUNCTION rim::AddNetsCommands)
