# The training side's benchmarks (never timed tests): `rim bench train` (a Stage-1 step, cached vs
# recomputed backbone tokens) and `rim bench distill` (a distillation run), subcommands of the one
# `rim bench` group.
rim_add_library(NAME rim_train_bench
  SRCS stage1_bench.cc distill_bench.cc commands.cc
  PUBLIC_LINK rim_train rim_bench CLI11::CLI11)
rim_add_commands(TARGET rim_train_bench HEADER train/bench/commands.h
                 FUNCTION rim::AddTrainBenchCommands)
