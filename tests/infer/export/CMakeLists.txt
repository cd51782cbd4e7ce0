if(TARGET rim_export)
  rim_add_test(NAME export_test SRCS export_test.cc LINK rim_export)
endif()
