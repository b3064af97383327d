# Issue 15 step 3: frozen PPO on the best encoder of the encoder screen
# (results/ppo_vae_encoders.md: conv 32, latent 10, beta 0.1, edge-weighted reconstruction
# term, 12 epochs on 4,278 frames). The checkpoint is git-ignored: rebuild it first with
#   python recipes/compare_encoders.py --frames <the two datasets of results/ppo_vae_encoders.md> \
#     --train results/ppo_vae_encoders_candidates.yaml --only conv32_edges5_e12 --holdout 0.2 \
#     --runs runs/compare_encoders
# then: python recipes/ppo_vae.py encoder=frozen_screen seed=0   (vae.latent_dim stays 10)
defaults:
  - schema_frozen
  - _self_
checkpoint: runs/compare_encoders/conv32_edges5_e12/encoder.pt
