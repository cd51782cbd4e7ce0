# The `rim bench` group with every side's benchmarks (run on tiny inputs, never timed).
rim_add_test(NAME bench_commands_test SRCS commands_test.cc
  LINK rim_train_bench rim_bench rim_data_commands)
