# @package _global_
# Item 2 (progress) alone on 64x64 px PointMass frames with the image models trained 3000
# steps: the setting that meets the >= 0.95 target (results/linearised.md, section 2). Since
# session 10 these are the recipe's defaults (data.image_size=64, train.steps_pixels=3000); the
# preset keeps them pinned and runs only data, the progress stage (it trains the four models it
# measures: state and image, linearised and plain VAE) and the report: about 11 min per seed
# on 2 cores (session 9, measured from scratch).
run_name: pointmass64-seed${seed}
stages: [data, progress, report]
data:
  image_size: 64
train:
  steps_pixels: 3000
