# recipes/train_encoder.py: train a state encoder on a dataset from our envs.
#   python recipes/train_encoder.py model=vae data=point_mass_frames
#   python recipes/train_encoder.py model=vae_a data=box_stacking model.margin=14
#   python recipes/train_encoder.py model=linearised data=point_mass_trajectories preset=quick
# A run lives in runs/train_encoder/<run_name>; `resume=true` continues it from its newest
# checkpoint (same command, same run_name).
defaults:
  - _self_
  - model: vae
  - data: point_mass_frames
  - logger: default
  - preset: null

seed: 0
run_name: ${model.name}-${data.name}-seed${seed}
resume: false
device: cpu
num_threads: null            # torch intra-op threads (null: torch's default)

train:
  epochs: 20
  steps: null                # stop at this many optimiser steps instead (or as well)
  batch_size: 64
  optimizer:
    name: adam
    lr: 1.0e-3
  grad_clip: null
  schedule_unit: ${oc.select:model.schedule_unit,step}   # beta/gamma advance per step or epoch
  log_every: 10              # steps between scalar logs (interval means)
  checkpoint_every: 1        # epochs between checkpoints
  keep_checkpoints: 2        # newest epoch checkpoints kept (null: all)
  progress: true

eval:
  samples: 512               # observations for the final latent plot and metrics

hydra:
  run:
    dir: runs/train_encoder/${run_name}
  sweep:
    dir: multirun/train_encoder
    subdir: ${run_name}
  job:
    chdir: false
