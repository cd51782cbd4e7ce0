# Sourced by scripts/demo, scripts/foundation and scripts/adaptation_study: the synthetic world's
# camera, flights, reference grid and network input, written once so that the foundation weights,
# the demo and the study see the same inputs (a 360 m world; on 240 m the recalls sit near chance).
view=(--world-size 360 --world-texel 0.5 --width 224 --height 168)
flight=(--alt-min 540 --alt-max 580 --pitch-min -90 --pitch-max -70)
grid=(--spacing 30 --altitudes 560 --pitches -90 --yaws 0,90,180,270)
size=112       # network input (multiple of 14)
keypoints=256  # per image for matching
