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
if "$check" "$run"; then
  rm -rf "$run"
else
  echo "pipeline_demo_ci: checks failed; run folder kept: $run"
  exit 1
fi
