# Issue 15, session 13: the best recipe of the encoder screen trained again, so that step 3
# (PPO, encoder=frozen_screen / finetune_screen) has its checkpoint and step 2 (the grid) its
# base recipe. `s13_edges5_long` is `s12_edges5_long` (= session 10's `s10_conv32_edges5_long`)
# with the same spec: conv 32, latent 10, beta 0.1, the edge-weighted reconstruction term x5,
# for 26 epochs, where session 12's 1,500 s budget stopped it (its loss still fell 0.03 % an
# epoch; the plateau rule, kept, never fired). Session 13 fixes the epochs instead of the
# budget: at this session's load (~95 s an epoch, not ~58 s) 1,500 s would stop after ~16
# epochs, and an epoch count gives the same encoder on any machine.
# Frames: tools/studies/ppo_vae_encoders/collect_s10.py scripted 3319 0 and random 18088 0.
# Rebuild: tools/studies/ppo_vae/runs_s13.sh encoder  (see its header).
defaults: {epochs: 5, batch_size: 64, lr: 1.0e-3, seed: 0}
candidates:
  s13_edges5_long:             # = s12_edges5_long = s10_conv32_edges5_long
    encoder: {family: conv, latent_dim: 10, width: 32}
    loss: {beta: 0.1, recon_weighting: edges, recon_weight: 5.0}
    epochs: 26
    stop: {plateau: 0.001, patience: 3}
  # Step 3's two informative grid cells (session 16): the same recipe at beta 1 and 10, where
  # figure 8 fails (0.11, 0.01) and the 1-epoch grid's probes do not. PPO on them:
  # runs_s13.sh cell-b1-s0 / cell-b10-s0.
  s13_edges5_long_beta1:
    encoder: {family: conv, latent_dim: 10, width: 32}
    loss: {beta: 1.0, recon_weighting: edges, recon_weight: 5.0}
    epochs: 26
    stop: {plateau: 0.001, patience: 3}
  s13_edges5_long_beta10:
    encoder: {family: conv, latent_dim: 10, width: 32}
    loss: {beta: 10.0, recon_weighting: edges, recon_weight: 5.0}
    epochs: 26
    stop: {plateau: 0.001, patience: 3}
