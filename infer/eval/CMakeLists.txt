rim_add_library(NAME rim_eval
  SRCS recall.cc
  PUBLIC_LINK rim_infer_core Eigen3::Eigen)
