rim_add_test(NAME rim_db_test NO_TORCH SRCS db_test.cc LINK rim_db_build opencv_core opencv_imgcodecs)
rim_add_test(NAME rim_correspondence_test NO_TORCH SRCS correspondence_test.cc LINK rim_db)
rim_add_test(NAME data_commands_test NO_TORCH SRCS commands_test.cc LINK rim_data_commands)
rim_add_test(NAME rim_photos_test NO_TORCH SRCS photos_test.cc
  LINK rim_photos rim_data_commands rim_db_build opencv_core opencv_imgcodecs)
