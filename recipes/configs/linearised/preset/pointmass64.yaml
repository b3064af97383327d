# @package _global_
# Item 2 (progress) on 64x64 px PointMass frames, the setting that meets the >= 0.95 target:
# the image models trained 3000 steps (the 32 px default: 1000), 3 seeds measured in
# results/linearised.md ("64 px, 3000 image steps"). Data, then the progress stage (it trains
# the four models it measures: state and image, linearised and plain VAE) and the report.
# Fresh, about 15-20 min per seed on 2 busy cores (two 3000-step 64 px image models of 6-9 min
# each, estimated from the measured 2000 resumed steps). Other stages at 64 px: add them.
run_name: pointmass64-seed${seed}
stages: [data, progress, report]
data:
  image_size: 64
train:
  steps_pixels: 3000
