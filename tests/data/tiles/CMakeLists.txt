rim_add_test(NAME rim_tiles_test NO_TORCH SRCS tileset_test.cc LINK rim_tiles rim_render rim_mesh)
