rim_add_test(NAME retrieval_test SRCS retrieval_test.cc ann_test.cc LINK rim_retrieval)
