rim_add_test(NAME rim_geo_test NO_TORCH SRCS geo_test.cc LINK rim_geo)
