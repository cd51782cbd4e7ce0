rim_add_test(NAME rim_photos_test NO_TORCH SRCS photos_test.cc
  LINK rim_photos rim_data_commands rim_db_build opencv_core opencv_imgcodecs)
