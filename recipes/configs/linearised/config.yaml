# recipes/linearised.py: write-up 000's study on PointMassPush (linearised latent spaces).
#   python recipes/linearised.py                    # the default run (64 px; ~43 min: session 10's 46.5 min with its RL stage of 842 s now 621 s)
#   python recipes/linearised.py preset=quick       # the whole study in a few minutes (smoke test)
#   python recipes/linearised.py stages=[data,models,sweep,progress]   # a subset of the stages
#   python recipes/linearised.py preset=kuka        # Part 2: KukaGrasp from three cameras
#   python recipes/linearised.py preset=multitask   # Part 2: one model across the three tasks
#   python recipes/linearised.py preset=rl          # item 5 only: PPO under 7 rewards, 3 seeds, 150k frames each
#   python recipes/linearised.py preset=pointmass64 # item 2 only: data, progress and report (64 px, 3000 image steps, the defaults)
# A run lives in runs/linearised/<run_name>; the same command continues a killed run: finished
# stages and cells are read back from their JSON files, encoders resume from their checkpoints.
defaults:
  - _self_
  - logger: default          # default (csv + wandb) | csv | none; or logger.backends=[...]
  - preset: null

seed: 0                      # seed of the models that are not swept (progress, plans, RL reward)
run_name: pointmass-seed${seed}
device: cpu
num_threads: 1               # torch intra-op threads: 1 avoids oversubscribing a busy 2-core machine (null: torch default)
progress: false              # tqdm bars
# Stages to run, in this order (a later stage trains or loads the models it needs). `kuka`
# and `multitask` (Part 2) are not in the default list: `preset=kuka` / `preset=multitask`
# run them, or add them here.
stages: [data, sweep, models, progress, interpolation, plans, rl, report]

data:
  image_size: 64             # pixels of the frames (write-up 000: 48); at 32 the 1-2 px mass is hardly drawn (progress 0.856)
  train_trajectories: 300
  test_trajectories: 50
  train_seed: 0              # reset seed of the first training episode
  test_seed: 1000000         # held-out trajectories: seeds never used for training
  max_steps: 200
  root: datasets/linearised   # datasets are generated once and reused by every run

# Training of every encoder (train_encoder): windows of Algorithm 1 for the linearised models,
# single frames (the same frames per step) for the plain VAEs.
train:
  steps_state: 2000          # optimiser steps of a state model (write-up: 30k)
  steps_pixels: 3000         # optimiser steps of an image model (64 px: progress Spearman 0.92 after 1000, 0.976 +- 0.009 after 3000 over 3 seeds)
  batch_size: 32             # windows per batch, state models (a plain VAE: batch_size * num_intermediate frames)
  pixel_batch_size: 16       # windows per batch, image models
  num_intermediate: 8
  endpoint_window: 5
  lr: 1.0e-3
  state_width: 256           # MLP width (encoder and decoder)
  pixel_width: 16            # conv width (encoder and decoder)
  pixel_norm: batch          # conv nets' normalisation, batch|none (none: the image models never left the mean frame)
  vae_beta: 1.0              # the plain VAE's KL weight
  # Image loss of the pixel models (null: LinearisedVAELoss/VAELoss defaults, Bernoulli
  # without a content term): pixel_likelihood bernoulli|gaussian, content_weight, content ssim|features.
  pixel_likelihood: null
  content_weight: null
  content: null
  # Extra reconstruction term on the moving pixels (null: off, the losses' "none"/0):
  # recon_weighting foreground|edges, recon_weight >= 0 (VAELoss / LinearisedVAELoss option).
  recon_weighting: null
  recon_weight: null
  include_endpoints: null    # true: the linearised image models also reconstruct each window's start and goal frames
  # Issue 13 item 4: a linearised image model that draws the small mass (null: the loss defaults, off).
  endpoint_weight: null      # with include_endpoints: each start/goal frame counts as this many intermediate frames (LinearisedVAELoss endpoint_weight)
  key_colours: null          # objects weighted by their known colour in the linearised image loss: a list of mass|block|goal
  key_weight: null           # weight of that colour-key term (LinearisedVAELoss key_weight, >= 0)
  key_tolerance: null        # colour distance (0-255) where the key weight falls to 0 (default 100)
  interpolation_weight: null # weight of the intermediate frames, a number or a schedule (warm-up: {kind: linear, start: 0.0, end: 1.0, steps: 1500}); needs include_endpoints
  self_reconstruction_weight: null  # > 0: also reconstruct every intermediate frame from its OWN code, with the same recon_weighting (LinearisedVAELoss self_reconstruction_weight; null: off)
  interpolation_trains_decoder: null  # false: the interpolation term trains the encoder only (decoder weights detached there), the decoder learns from self_reconstruction alone; null: true (Algorithm 1)
  latent_interpolation_weight: null  # > 0: |lerp code - the frame's own code|^2 over the codes' spread, linearity in latent space (needs self_reconstruction_weight; null: off)
  freeze_encoder_after: null # an optimiser step: from it on the linearised image model's encoder is frozen (codes detached), a decoder-only tail (LinearisedVAELoss freeze_encoder_after; null: off)
  warm_start: null           # null | vae_pixels (this run's plain image VAE, trained first) | an encoder.pt path: the linearised image model starts from those weights
  # Frame decoder: a second decoder fitted (fit_frame_decoder) to a frozen image encoder's codes
  # of the training frames, plain autoencoding with the recon_weighting and key terms above;
  # the plans stage decodes the same latent lerp with it too (rows "...+framedec").
  frame_decoder_steps: 0     # 0: off; > 0: optimiser steps of each frame decoder (128 frames a step)
  frame_decoder_models: [lin_pixels, vae_pixels]   # which image models get one

# 1. Dimension sweep of the interpolation-reconstruction loss (state models, lerp).
sweep:
  latent_dims: [2, 4, 5, 6, 8, 12, 16]
  seeds: [0, 1, 2]
  eval_windows: 512          # held-out windows the loss is measured on

# 2-4. Models of the progress, interpolation and plan stages.
latent:
  state: 8                   # latent size of the state models
  pixels: 64                 # latent size of the image models (write-up 000: 64)
slerp_pixels: false          # also train an image model with slerp (a state slerp model is always trained)

progress_eval:
  trajectories: 50           # held-out trajectories measured (all of data.test_trajectories)
  curves: 10                 # trajectories drawn per panel
plans:
  trajectories: 50           # held-out start/goal pairs scored
  strips: 3                  # of them shown as strips
  strip_frames: 10           # frames per strip
  move_tolerance: 0.02       # block displacement per step that counts as a move
  contact_margin: 0.1        # distance beyond contact still counted as contact

# 5. PPO on PointMassPush under several rewards (policy input: state + goal).
rl:
  # Reward names: an env reward alone (sparse | dense | push), the latent term alone
  # (latent_potential | latent_distance: LatentDistanceReward replaces the env reward), or
  # "<env reward>+<latent form>" (the latent term times added_latent_scale added to the env
  # reward, replace_reward=False). dense: minus the change of the true block-goal L1
  # distance (the env's; 0 until the block moves). push: OUR pushing shaping, not write-up
  # 000's -- dense plus the change of the mass-block gap (push_approach_weight) plus
  # push_success_bonus at success: a known-solvable reference.
  rewards: [latent_potential, latent_distance, sparse, dense, sparse+latent_potential,
            sparse+latent_distance, push]
  # Which linearised model computes the latent reward: `state` (the 8-D state against the goal
  # state) or `pixels` (the frame against the goal image, the write-up's setting). The image
  # models of this CPU budget do not yet draw the small mass and block (see results), so the
  # state model is the default.
  reward_model: state
  seeds: [0, 1, 2]
  latent_scale: 1.0          # factor on the latent term when it replaces the env reward
  added_latent_scale: 1.0    # factor on the latent term when it is added to an env reward
  # Discount of latent_potential's shaping d_t - gamma * d_{t+1}: 1.0 is methods.md's (and
  # VIPRewardTransform's) d_t - d_{t+1}, the form of the recorded rows; ${rl.ppo.gamma} is
  # Ng et al.'s policy-invariant form for PPO's discount.
  potential_gamma: 1.0
  push_approach_weight: 1.0  # push: weight of the mass-block approach term
  push_success_bonus: 1.0    # push: reward on the step that reaches the goal
  # push: approach the block (block) or the push point behind it on the goal line (behind:
  # PPO learns to push within 150k frames with it, not with block; results/linearised.md 5)
  push_target: behind
  # Policy and critic input: state_goal (10-D: state, goal; sessions <= 10) or relative
  # (14-D: also block - mass and goal - block).
  policy_input: relative
  num_envs: 16               # env copies stepped together in training (SyncVectorGymEnv; 8: ~2x the frames/s of 1)
  max_episode_steps: 100
  eval_every: 5              # batches between evaluations (the curves)
  eval_episodes: 10
  final_episodes: 30
  strip_episodes: 2          # episodes per reward shown as strips (seed 0)
  strip_frames: 12
  ppo:
    total_frames: 50000      # per PPO run (7 rewards x 3 seeds: 621 s measured); preset=rl: 150k, the section-5 study
    frames_per_batch: 2000
    minibatch_size: 500
    epochs: 10
    lr: 3.0e-4
    gamma: 0.99
    gae_lambda: 0.95
    entropy_coeff: 0.0
    checkpoint_every: 1
  hidden_sizes: [64, 64]

# Part 2, item 6 (stage `kuka`): KukaGrasp scripted grasps from three cameras (the env's
# `views` option), one linearised and one plain VAE shared by the views; CPU-sized defaults.
kuka:
  views: [left_shoulder, right_shoulder, gripper]
  image_size: 32
  num_objects: 3
  train_episodes: 60         # successful scripted grasps (failed ones are skipped)
  test_episodes: 12          # held-out: other reset seeds, so unseen object arrangements
  train_seed: 0
  test_seed: 1000000
  root: datasets/linearised_kuka
  workers: 2                 # processes recording episodes (the split does not depend on it)
  latent: 64
  steps: 1500
  batch_size: 16             # windows per batch (a plain VAE: batch_size * num_intermediate frames)
  num_intermediate: 4        # episodes are 6-10 frames long
  endpoint_window: 1
  lr: 1.0e-3
  width: 16
  pixel_norm: batch
  vae_beta: 1.0
  pixel_likelihood: null
  content_weight: null
  content: null
  curves: 12                 # held-out episodes drawn per panel
  strips: 2                  # held-out episodes shown as strips

# Part 2, item 7 (stage `multitask`, `preset=multitask`): one linearised VAE trained on
# PointMassPush (data.*, windows as train.*), KukaGrasp (kuka.*, all its views) and box-stacking
# move sequences (multitask.box.*) together, against each task's single-task linearised model.
# One image size for all: data.image_size (preset=multitask sets kuka.image_size to it).
multitask:
  seeds: [0]                 # seeds of the shared and of the single-task models compared
  tasks: [pointmass, kuka, box]  # what the shared models train on (a subset: an ablation; all three are measured)
  # Shared models, one per entry: windows of *every* task per step (each task keeps its own
  # num_intermediate / endpoint_window). 16: a step sees what a step of each single-task model
  # sees (3x the compute); 5: about one single-task model's compute per step.
  batch_per_task: [16, 5]
  steps: 1500                # optimiser steps of a shared model (the single-task KukaGrasp and box models: 1500)
  num_intermediate: 4        # frames per window of every task (drawn with replacement; each task keeps its endpoint_window)
  latent: 64                 # latent size of the shared and the single-task box models
  lr: 1.0e-3
  width: 16
  pixel_norm: batch
  pixel_likelihood: null
  content_weight: null
  content: null
  curves: 12                 # held-out trajectories drawn per panel
  strips: 2                  # held-out trajectories per task shown as strips
  # Box stacking: shortest legal move sequences between a start and a goal state (2-3 moves,
  # 3-4 frames; trl_staterep.data.box_sequences), each filmed from `views`.
  box:
    views: [front, left, right]
    train_sequences: 100
    test_sequences: 30       # held-out: other seed, so unseen images (the 84 start/goal pairs recur)
    train_seed: 0
    test_seed: 1000000
    min_moves: 2
    nuisance: frame          # frame: fresh nuisance per image, as BoxStackingEnv renders; sequence: one scene per sequence
    root: datasets/linearised_box
    # The single-task box model (sized like the KukaGrasp one).
    steps: 1500
    batch_size: 16
    num_intermediate: 4
    endpoint_window: 1
    lr: 1.0e-3
    width: 16
    pixel_norm: batch
    pixel_likelihood: null
    content_weight: null
    content: null
    # State read-out (trl_staterep.eval.box_readout): a CNN from a box image to one of the 12
    # states, trained on rendered frames with their true states (fresh nuisance, a share
    # blurred), to score the decoded box plans by state. Cached in the run's models/ folder.
    readout:
      train_per_state: 300   # rendered frames per state and view (training)
      test_per_state: 50     # held-out frames per state and view (another seed): its accuracy
      steps: 1500
      batch_size: 64
      lr: 1.0e-3
      width: 32
      blur_sigmas: [0.0, 0.0, 0.5, 1.0, 1.5]  # Gaussian blur of a training batch, drawn per step
      seed: 0

hydra:
  run:
    dir: runs/linearised/${run_name}
  job:
    chdir: false
