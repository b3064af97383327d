# Issue 15, session 13: the best recipe of the encoder screen trained again, so that step 3
# (PPO, encoder=frozen_screen / finetune_screen) has its checkpoint and step 2 (the grid) its
# base recipe. `s13_edges5_long` is `s12_edges5_long` (= session 10's `s10_conv32_edges5_long`)
# with the same spec: conv 32, latent 10, beta 0.1, the edge-weighted reconstruction term x5,
# trained until a plateau (best loss of the last 3 epochs < 0.1 % below the best before them)
# or 1,500 s of training (2-core shared CPU: the budget, not the plateau, ended session 12's
# run after 26 epochs, so the epoch count depends on the machine's load).
# Frames: tools/studies/ppo_vae_encoders/collect_s10.py scripted 3319 0 and random 18088 0.
# Rebuild: tools/studies/ppo_vae/runs_s13.sh encoder  (see its header).
defaults: {epochs: 5, batch_size: 64, lr: 1.0e-3, seed: 0}
candidates:
  s13_edges5_long:             # = s12_edges5_long = s10_conv32_edges5_long
    encoder: {family: conv, latent_dim: 10, width: 32}
    loss: {beta: 0.1, recon_weighting: edges, recon_weight: 5.0}
    epochs: 100
    stop: {plateau: 0.001, patience: 3, budget_s: 1500}
