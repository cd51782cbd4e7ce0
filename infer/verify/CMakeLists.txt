# Geometric verification: USAC-MAGSAC fundamental matrices (re-ranking) and RANSAC-PnP with
# Levenberg-Marquardt refinement (the pose). No torch.
rim_add_library(NAME rim_verify NO_TORCH
  SRCS verify.cc
  PUBLIC_LINK rim_geo Eigen3::Eigen
  PRIVATE_LINK opencv_core opencv_calib3d)
