rim_add_test(NAME match_test SRCS matchers_test.cc LINK rim_match)
