# Issue 17: hostile and careless inputs (input, expected words in the error, nothing written).
rim_add_test(NAME rim_robustness_test NO_TORCH SRCS db_robustness_test.cc LINK rim_db opencv_core opencv_imgcodecs)
rim_add_test(NAME rim_robustness_lock_test NO_TORCH SRCS output_lock_test.cc LINK rim_data_commands rim_db)
rim_add_test(NAME rim_robustness_train_index_test SRCS train_index_test.cc
  LINK rim_train_commands rim_localize_commands rim_data_commands rim_localize rim_db opencv_core opencv_imgproc opencv_imgcodecs)
rim_add_test(NAME rim_robustness_values_test NO_TORCH SRCS input_values_test.cc
  LINK rim_data_commands rim_db rim_mesh opencv_core opencv_imgcodecs)
