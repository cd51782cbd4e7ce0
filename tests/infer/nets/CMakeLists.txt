rim_add_test(NAME nets_test
  SRCS dinov2_test.cc salad_test.cc vpr_model_test.cc encode_test.cc
  LINK rim_nets opencv_core opencv_imgcodecs)
# VGG streams, DeDoDe detector/descriptors, RIM student decoder.
rim_add_test(NAME dedode_test SRCS dedode_test.cc rim_student_test.cc LINK rim_nets)
# The RIM model (shared backbone: global + dense + keypoints), keypoint frames.
rim_add_test(NAME rim_model_test SRCS rim_model_test.cc LINK rim_nets)
# The shipped foundation weights (weights/foundation) load and reproduce their fingerprint.
rim_add_test(NAME foundation_test SRCS foundation_test.cc LINK rim_nets)
