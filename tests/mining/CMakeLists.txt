rim_add_test(NAME mining_test SRCS hard_negatives_test.cc LINK rim_mining)
