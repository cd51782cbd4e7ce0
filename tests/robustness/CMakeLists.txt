# Issue 17: hostile and careless inputs (input, expected words in the error, nothing written).
rim_add_test(NAME rim_robustness_test NO_TORCH SRCS db_robustness_test.cc LINK rim_db_build opencv_core opencv_imgcodecs)
