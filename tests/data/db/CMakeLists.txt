rim_add_test(NAME rim_db_test NO_TORCH SRCS db_test.cc LINK rim_db_build opencv_core opencv_imgcodecs)
rim_add_test(NAME rim_correspondence_test NO_TORCH SRCS correspondence_test.cc LINK rim_db)
