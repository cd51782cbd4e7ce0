rim_add_test(NAME infer_core_test SRCS image_test.cc memory_test.cc precision_test.cc
  LINK rim_infer_core opencv_core opencv_imgcodecs)
