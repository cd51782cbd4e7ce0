rim_add_library(NAME rim_weights
  SRCS tensor_map.cc safetensors.cc pytorch_checkpoint.cc load.cc
  PUBLIC_LINK rim_infer_core)
