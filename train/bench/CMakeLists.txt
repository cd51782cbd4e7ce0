# The training side's benchmarks.
rim_add_executable(NAME distill_bench SRCS distill_bench.cc LINK rim_train)
