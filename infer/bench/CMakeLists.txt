# `rim bench`: speed and peak memory of the SALAD retriever, and with --rim of the RIM model and
# its parts vs SALAD + separate DeDoDe-G, with --query the paper's per-query latency protocol;
# `rim bench match` the matchers and local networks (benchmarks, never timed tests).
rim_add_library(NAME rim_bench
  SRCS bench.cc rim_bench.cc query_bench.cc confidence_bench.cc match_bench.cc profile.cc commands.cc
  PUBLIC_LINK rim_nets rim_match rim_localize rim_retrieval rim_verify rim_eval rim_infer_core)
rim_add_commands(TARGET rim_bench HEADER infer/bench/commands.h FUNCTION rim::AddBenchCommands)
