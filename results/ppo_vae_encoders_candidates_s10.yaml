# Issue 15 step 1, session 10: the screen's best recipe (conv32_edges5: conv VAE, latent 10,
# beta 0.1, edge-weighted reconstruction x5) trained until its loss stops falling, on the
# session-10 frames (tools/studies/ppo_vae_encoders/collect_s10.py). `epochs` is a ceiling:
# training ends after the first epoch where the best loss of the last 3 epochs is < 0.1 %
# below the best before them, or once budget_s seconds of training are spent
# (the budgets fit a 70-minute session on a 2-core machine at load ~5).
defaults: {epochs: 5, batch_size: 64, lr: 1.0e-3, seed: 0}
candidates:
  s10_conv32_edges5_long:
    encoder: {family: conv, latent_dim: 10, width: 32}
    loss: {beta: 0.1, recon_weighting: edges, recon_weight: 5.0}
    epochs: 100
    stop: {plateau: 0.001, patience: 3, budget_s: 1500}
  s10_conv64_edges5:          # the next lever if time allows: a wider conv at latent 10
    encoder: {family: conv, latent_dim: 10, width: 64}
    loss: {beta: 0.1, recon_weighting: edges, recon_weight: 5.0}
    epochs: 100
    stop: {plateau: 0.001, patience: 3, budget_s: 720}
