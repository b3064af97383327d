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
