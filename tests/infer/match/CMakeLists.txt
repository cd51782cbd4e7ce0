rim_add_test(NAME match_test SRCS matchers_test.cc LINK rim_match)
rim_add_test(NAME pair_match_test SRCS pair_match_test.cc
  LINK rim_match_commands opencv_core opencv_imgproc opencv_imgcodecs)
rim_add_test(NAME dual_softmax_kernels_test SRCS dual_softmax_kernels_test.cc
  LINK rim_match rim_match_kernels)
