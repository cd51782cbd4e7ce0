rim_add_library(NAME rim_losses
  SRCS metric_losses.cc local_distill.cc correspondence.cc
  PUBLIC_LINK rim_infer_core)
