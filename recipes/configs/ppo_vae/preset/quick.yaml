# @package _global_
# `make demo`: the whole recipe in a few minutes on 2 CPU cores -- a small random-policy
# frame set, a small conv VAE for 2 epochs, four PPO batches of 1024 frames, 10 evaluation episodes per split.
# Numbers from it are a smoke test, not results.
num_threads: 1               # 2 busy cores: one torch thread avoids OpenMP oversubscription
frames:
  size: 1000
vae:
  family: conv
  width: 16
  epochs: 2
  batch_size: 64
  log_every: 5
ppo:
  total_frames: 4096
  frames_per_batch: 1024
  minibatch_size: 512
  epochs: 4
  checkpoint_every: 1
eval:
  episodes: 10
# A fresh run per demo, so `make demo` can run again: the default run name gets the time. An
# explicit run_name=X is used as it is, so `preset=quick run_name=X resume=true` resumes X.
run_name: quick-${encoder.mode}-${env.name}-${now:%Y-%m-%d_%H-%M-%S}
