# recipes/train_encoder.py: train a state encoder on a dataset from our envs.
#   python recipes/train_encoder.py model=vae data=point_mass_frames
#   python recipes/train_encoder.py model=vae_a data=box_stacking model.margin=14
#   python recipes/train_encoder.py model=linearised data=point_mass_trajectories preset=quick
# A run lives in runs/train_encoder/<run_name>; `resume=true` continues it from its newest
# checkpoint (same command, same run_name).
defaults:
  - train_encoder_schema
  - _self_
  - model: vae
  - data: point_mass_frames
  - logger: default
  - preset: null

# Every key's type and default is a dataclass in trl_staterep/configs.py (TrainEncoderConfig:
# seed, run_name = ${model.name}-${data.name}-seed${seed}, resume, device = cpu, num_threads;
# train = TrainConfig: epochs 20, steps, batch_size 64, optimizer {name: adam, lr: 1e-3}
# (adam/adamw also take flat: unset = one flat update, same numbers, for models of at most
# 262,144 values; true = always; false = never),
# grad_clip, schedule_unit (the model's, else step), log_every 10, checkpoint_every 1,
# keep_checkpoints 2, progress; eval.samples 512). Override any of them, e.g. train.epochs=5.

hydra:
  run:
    dir: runs/train_encoder/${run_name}
  sweep:
    # Dated, as ppo_vae's: undated, a second sweep landed in the first one's run folders.
    dir: multirun/train_encoder/${now:%Y-%m-%d_%H-%M-%S}
    # The job number keeps sweep points apart when the swept key is not in run_name
    # (e.g. -m model.encoder.latent_dim=4,8 or model.beta=0.1,1): without it they shared one
    # folder, the second overwrote the first's .hydra/config.yaml and then stopped the sweep
    # on the first's checkpoints.
    subdir: ${run_name}-${hydra.job.num}
  job:
    chdir: false
