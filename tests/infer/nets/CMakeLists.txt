rim_add_test(NAME nets_test
  SRCS dinov2_test.cc salad_test.cc vpr_model_test.cc image_test.cc encode_test.cc
  LINK rim_nets opencv_core opencv_imgcodecs)
if(TARGET rim_bench)
  rim_add_test(NAME bench_test SRCS bench_test.cc LINK rim_bench)
endif()
# VGG streams, DeDoDe detector/descriptors, RIM student decoder.
if(EXISTS "${PROJECT_SOURCE_DIR}/infer/nets/dedode.h")
  rim_add_test(NAME dedode_test SRCS dedode_test.cc rim_student_test.cc LINK rim_nets)
endif()
# The RIM model (shared backbone: global + dense + keypoints), keypoint frames.
if(EXISTS "${PROJECT_SOURCE_DIR}/infer/nets/rim_model.h")
  rim_add_test(NAME rim_model_test SRCS rim_model_test.cc LINK rim_nets)
endif()
# The shipped foundation weights (weights/foundation) load and reproduce their fingerprint.
rim_add_test(NAME foundation_test SRCS foundation_test.cc LINK rim_nets)
