rim_add_library(NAME rim_weights
  SRCS tensor_map.cc mapped_file.cc safetensors.cc zip_archive.cc restricted_unpickler.cc
       pytorch_checkpoint.cc load.cc state_dict.cc model_info.cc commands.cc
  PUBLIC_LINK rim_infer_core)
rim_add_commands(TARGET rim_weights HEADER infer/weights/commands.h FUNCTION rim::AddWeightsCommands)
