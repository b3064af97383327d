# @package _global_
# The whole study in a few minutes on 2 CPU cores: tiny datasets, a few hundred steps, two
# latent sizes and two seeds in the sweep, one short PPO run per reward. A smoke test, not results.
num_threads: 1
run_name: quick-seed${seed}
data:
  image_size: 16
  train_trajectories: 24
  test_trajectories: 6
train:
  steps_state: 60
  steps_pixels: 30
  batch_size: 8
  pixel_batch_size: 4
  num_intermediate: 4
  state_width: 64
  pixel_width: 8
sweep:
  latent_dims: [2, 5]
  seeds: [0, 1]
  eval_windows: 32
latent:
  state: 5
  pixels: 8
slerp_pixels: false
progress_eval:
  trajectories: 6
  curves: 4
plans:
  trajectories: 6
  strips: 2
  strip_frames: 6
rl:
  seeds: [0]
  num_envs: 2
  max_episode_steps: 20
  eval_every: 1
  eval_episodes: 2
  final_episodes: 3
  strip_episodes: 1
  strip_frames: 6
  ppo:
    total_frames: 400
    frames_per_batch: 200
    minibatch_size: 100
    epochs: 2
