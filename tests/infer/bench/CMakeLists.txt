# The benchmarks run end to end on tiny models (their numbers are never checked).
rim_add_test(NAME bench_test SRCS bench_test.cc LINK rim_bench)
