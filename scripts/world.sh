# Sourced by scripts/demo, scripts/foundation and scripts/adaptation_study: the synthetic world's
# camera, flights, reference grid and network input, written once so that the foundation weights,
# the demo and the study see the same inputs (a 360 m world; on 240 m the recalls sit near chance).
world=(--world-size 360 --world-texel 0.5)
camera=(--width 224 --height 168)
view=("${world[@]}" "${camera[@]}")
flight=(--alt-min 540 --alt-max 580 --pitch-min -90 --pitch-max -70)
grid=(--spacing 30 --altitudes 560 --pitches -90 --yaws 0,90,180,270)
size=112       # network input (multiple of 14)
keypoints=256  # per image for matching

# The numeric environment (docs/results.md, "Reproducibility"). OpenBLAS picks its GEMM kernels for
# the CPU it detects when the library loads, unless OPENBLAS_CORETYPE names them, and sizes its
# blocks from the L2 cache it detects unless OPENBLAS_L2_SIZE gives it; another kernel or block
# size sums in another order, and the last-bit differences grow through training into other
# weights and other tables (a Stage 2 trained with OPENBLAS_CORETYPE unset moved its recalls by up
# to 0.6 points). Both are pinned here, to what the project's machines set, when the environment
# leaves them unset: every x86-64 AVX2 machine then runs the same kernels. A value the
# environment sets is kept (and printed), since it was chosen on purpose; runs then match the
# docs' tables only where it is the same.
if [ "$(uname -m)" = x86_64 ] && grep -qw avx2 /proc/cpuinfo 2>/dev/null; then
  export OPENBLAS_CORETYPE="${OPENBLAS_CORETYPE:-Haswell}"
  export OPENBLAS_L2_SIZE="${OPENBLAS_L2_SIZE:-512}"
fi
numeric_env="OPENBLAS_CORETYPE=${OPENBLAS_CORETYPE:-} OPENBLAS_L2_SIZE=${OPENBLAS_L2_SIZE:-} $(uname -m)"
