#!/usr/bin/env bash
# ctest pipeline_demo_ci: the demo's whole pipeline in its reduced profile (RIM_DEMO_PROFILE=ci,
# scripts/demo) in a fresh folder under the build folder, then pipeline_check on the run folder.
# Usage: run_pipeline_ci.sh SOURCE_DIR BUILD_DIR PIPELINE_CHECK
# The run folder is removed when every check passes and kept (its path printed) when one fails.
# RIM_PIPELINE_THREADS (default 2) fixes the threads of every rim call, so the float results do
# not depend on the machine's core count.
set -euo pipefail
src="$1" build="$2" check="$3"
run="$(mktemp -d "$build/pipeline_ci.XXXXXX")"
echo "pipeline_demo_ci: run folder $run"
status=0
RIM_DEMO_PROFILE=ci RIM_SKIP_BUILD=1 RIM_BUILD_DIR="$build" RUN_DIR="$run" \
  "$src/scripts/demo" -q --threads "${RIM_PIPELINE_THREADS:-2}" || status=$?
if [ "$status" != 0 ]; then
  echo "pipeline_demo_ci: scripts/demo failed (exit $status); run folder kept: $run"
  exit 1
fi
# The run's fingerprint: the numeric environment and the hash of every trained weight file and of
# the mined triplets, so that two machines' logs tell at a glance whether they trained the same
# (docs/results.md, "Reproducibility").
echo "pipeline_demo_ci: numeric environment $(cat "$run/.numeric_env" 2>/dev/null)"
(cd "$run" && sha256sum stage1/stage1.safetensors stage2/stage2.safetensors teacher/*.safetensors \
   distill/student.safetensors mined/triplets.csv 2>/dev/null | sed 's/^/pipeline_demo_ci: sha256 /')
if "$check" "$run"; then
  rm -rf "$run"
else
  echo "pipeline_demo_ci: checks failed; run folder kept: $run"
  exit 1
fi
