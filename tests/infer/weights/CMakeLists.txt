rim_add_test(NAME weights_test
  SRCS torch_file_builder.cc pytorch_checkpoint_test.cc state_dict_test.cc model_info_test.cc
  LINK rim_weights)
