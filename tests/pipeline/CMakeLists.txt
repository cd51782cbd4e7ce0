# pipeline_demo_ci: the demo's whole pipeline (pretrain, Stage 1, mining, Stage 2, pairs, teacher,
# distillation, export, index, eval) end to end in its reduced profile (RIM_DEMO_PROFILE=ci), then
# pipeline_check asserts every stage's outputs and the orderings on the zero-shot test area
# (Stage 1 > pretrained start, re-ranking > retrieval, PnP localizes some queries within 5 m / 5 deg).
# A few minutes on two cores; `ctest -L pipeline` selects it, `ctest -LE pipeline` leaves it out.
rim_add_executable(NAME pipeline_check SRCS pipeline_check.cc LINK nlohmann_json::nlohmann_json NO_TORCH)
add_test(NAME pipeline_demo_ci
  COMMAND bash "${CMAKE_CURRENT_SOURCE_DIR}/run_pipeline_ci.sh" "${PROJECT_SOURCE_DIR}" "${PROJECT_BINARY_DIR}"
          "$<TARGET_FILE:pipeline_check>")
# PROCESSORS 2: under `ctest -j2` no other test shares the two cores with it (its timings and the
# TIMEOUT assume them; the full Stage 2 of the retriever adaptation takes most of its time).
set_tests_properties(pipeline_demo_ci PROPERTIES LABELS pipeline TIMEOUT 2400 PROCESSORS 2)
