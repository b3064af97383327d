# @package _global_
# Part 2, item 7 alone: one linearised VAE trained on PointMassPush, KukaGrasp (all its views)
# and box-stacking move sequences together, against the single-task linearised models of each
# task (trained here too when missing), per task on held-out trajectories: progress
# correlation and plan strips. One image size for every task: data.image_size (32 px; 64 is
# `data.image_size=64`). Sizes: the `multitask` block of config.yaml.
run_name: multitask-${data.image_size}px-seed${seed}
stages: [multitask, report]
kuka:
  image_size: ${data.image_size}
# Pinned to section 7's sizes (32 px; the single-task PointMassPush model 1000 image steps)
# since session 10 made the PointMass defaults 64 px / 3000 steps; 64 px stays an override.
data:
  image_size: 32
train:
  steps_pixels: 1000
