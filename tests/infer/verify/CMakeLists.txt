rim_add_test(NAME verify_test NO_TORCH SRCS verify_test.cc LINK rim_verify)
