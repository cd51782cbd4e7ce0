rim_add_test(NAME localize_test SRCS localize_test.cc
  LINK rim_localize rim_export rim_db_build opencv_core opencv_imgproc opencv_imgcodecs)
rim_add_test(NAME matching_eval_test SRCS matching_eval_test.cc
  LINK rim_localize rim_db_build)
rim_add_test(NAME localize_commands_test SRCS commands_test.cc
  LINK rim_localize_commands rim_matching_commands)
rim_add_test(NAME conventions_test SRCS conventions_test.cc
  LINK rim_localize rim_db_build opencv_core opencv_imgproc opencv_imgcodecs)
rim_add_test(NAME confidence_test SRCS confidence_test.cc LINK rim_localize rim_localize_commands)
rim_add_test(NAME carried_calibration_test SRCS carried_calibration_test.cc
  LINK rim_localize_commands rim_export_commands rim_db_build opencv_core opencv_imgproc opencv_imgcodecs)
