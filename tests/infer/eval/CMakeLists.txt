rim_add_test(NAME eval_test SRCS recall_test.cc localization_test.cc bootstrap_test.cc LINK rim_eval)
rim_add_test(NAME eval_commands_test SRCS eval_commands_test.cc
  LINK rim_eval_commands rim_db_build opencv_core)
