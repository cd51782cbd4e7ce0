rim_add_test(NAME rim_mesh_test NO_TORCH SRCS mesh_test.cc world_test.cc LINK rim_mesh opencv_core opencv_imgcodecs)
