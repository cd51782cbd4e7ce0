# Descriptor matchers: dual-softmax (DeDoDe) and mutual nearest neighbours.
rim_add_library(NAME rim_match
  SRCS matchers.cc
  PUBLIC_LINK rim_infer_core)
