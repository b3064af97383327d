# recipes/ppo_vae.py: PPO on compressed RGB for KukaGrasp (write-up 001).
#   python recipes/ppo_vae.py                         # frozen VAE latents, latent 10, beta 0.1
#   python recipes/ppo_vae.py encoder=none            # pixel baseline (CNN on pixels in [0, 1])
#   python recipes/ppo_vae.py encoder=none encoder.pixel_policy=mlp encoder.scale_pixels=false
#                                                     # the write-up's literal raw-pixel MLP
#   python recipes/ppo_vae.py encoder=finetune        # joint fine-tuning (PPO + VAE loss)
#   python recipes/ppo_vae.py preset=quick            # `make demo`: a few minutes end to end
#   python recipes/ppo_vae.py -m vae.latent_dim=1,2,3,4,5,7,10,25,100,1000 vae.beta=0.1,1,10 seed=0,1,2
#   python recipes/summarise_sweep.py multirun/ppo_vae/<date>   # figure-8 heat map + table
# A run lives in runs/ppo_vae/<run_name>; `resume=true` continues every stage of it.
defaults:
  - _self_
  - env: kuka
  - encoder: frozen
  - ppo: writeup001
  - collector: single
  - logger: default
  - preset: null

seed: 0
resume: false
device: auto                 # auto: a GPU when present
num_threads: null            # torch intra-op threads (null: torch's default)
progress: true
run_name: ${encoder.mode}-${env.name}-lat${vae.latent_dim}-beta${vae.beta}-seed${seed}
# End the run after a stage: `frames` (collect the dataset only) or `encoder` (frames + VAE, the
# encoder then serves other runs through encoder.checkpoint=<run>/encoder/encoder.pt).
stop_after: null

# Stage 1: the frame dataset the VAE trains on (skipped when encoder.checkpoint is set or
# encoder.mode=none). An existing complete dataset at `path` is reused as it is.
frames:
  policy: random             # random | scripted (KukaGrasp grasp script) | expert (PointMassPush) | ppo
  size: 100000               # write-up 001: about 111k frames of its pixel-baseline PPO run
  seed: 0
  path: datasets/ppo_vae_frames/${env.name}_${frames.policy}_${env.image_size}px_${frames.size}_seed${frames.seed}

# Stage 2: the VAE / beta-VAE (write-up 001: ResNet-18 trunk without avgpool/fc, two linear
# heads; decoder Linear(d, 512)-ReLU-Linear(512, 6912); BCE + beta KL; Adam 1e-3, batch 64,
# 10 epochs). Skipped when encoder.checkpoint points at an existing encoder.
vae:
  family: resnet18           # conv | resnet18 (trl_staterep.modules.build_encoder families)
  latent_dim: 10
  beta: 0.1
  width: null                # null: the family's default
  depth: null
  norm: null                 # null: the family's default (batch for resnet18)
  decoder_family: mlp
  decoder_width: 512
  decoder_depth: 1
  epochs: 10
  batch_size: 64
  lr: 1.0e-3
  log_every: 50

# Stage 4: deterministic evaluation on the training objects and on the test split.
eval:
  episodes: 100
  seed: 1000000              # evaluation episodes never reuse training seeds
  test_split: true           # also evaluate with env.test_kwargs (KukaGrasp: is_test=true)
  image_strips: true         # the first episode of each split as a PNG strip
  during_training_every: 0   # batches between evaluations while training (0: only at the end)
  during_training_episodes: 10
  reconstruction_frames: 8   # finetune: frames of a policy rollout pictured after PPO

hydra:
  run:
    dir: runs/ppo_vae/${run_name}
  sweep:
    dir: multirun/ppo_vae/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${run_name}
  job:
    chdir: false
