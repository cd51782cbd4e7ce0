rim_add_library(NAME rim_losses
  SRCS metric_losses.cc local_distill.cc
  PUBLIC_LINK rim_infer_core)
target_sources(rim_losses PRIVATE correspondence.cc)
