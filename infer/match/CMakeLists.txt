# Descriptor matchers: dual-softmax (DeDoDe) and mutual nearest neighbours.
rim_add_library(NAME rim_match
  SRCS matchers.cc
  PUBLIC_LINK rim_infer_core)
if(TARGET rim_nets)
  rim_add_executable(NAME local_bench SRCS local_bench.cc LINK rim_match rim_nets)
endif()
