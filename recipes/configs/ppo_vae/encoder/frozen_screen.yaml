# Issue 15 step 3: frozen PPO on the best encoder of the encoder screen
# (results/ppo_vae_encoders.md, session 13: `s13_edges5_long` = session 10/12's best recipe:
# conv 32, latent 10, beta 0.1, edge-weighted reconstruction term x5, trained for 26 epochs
# on session 10's frames). The checkpoint is git-ignored: rebuild it first with
#   tools/studies/ppo_vae/runs_s13.sh frames    # collect_s10.py scripted 3319 0, random 18088 0
#   tools/studies/ppo_vae/runs_s13.sh encoder   # = python recipes/compare_encoders.py \
#     --frames datasets/enc10/KukaGrasp_scripted_48px_3319_seed0 \
#              datasets/enc10/KukaGrasp_random_48px_18088_seed0 \
#     --train results/ppo_vae_encoders_candidates_s13.yaml --only s13_edges5_long --holdout 0.2 \
#     --runs runs/compare_encoders_s13
# then: python recipes/ppo_vae.py encoder=frozen_screen seed=0   (vae.latent_dim stays 10),
# or the queue: tools/studies/ppo_vae/runs_s13.sh frozen-s0
defaults:
  - schema_frozen
  - _self_
checkpoint: runs/compare_encoders_s13/s13_edges5_long/encoder.pt
