rim_add_library(NAME rim_mining
  SRCS hard_negatives.cc
  PUBLIC_LINK rim_infer_core Eigen3::Eigen)
