rim_add_test(NAME eval_test SRCS recall_test.cc localization_test.cc bootstrap_test.cc LINK rim_eval)
