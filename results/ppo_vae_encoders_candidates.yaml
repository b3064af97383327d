# Issue 15's encoder screen: candidate VAEs for `recipes/compare_encoders.py --train`.
# All at the issue's target cell (latent 10, beta 0.1) unless the name says otherwise; trained
# on the same frames (the non-held-out episodes), 48x48 as the env gives them.
# Sized for the shared 2-core CPU (~10-15 min each); ResNet-18 does not fit that budget here
# (one batch of 64 takes ~21 s at width 32 and ~61 s at width 64 against ~2.7 s for conv 32,
# measured under load), so the ResNet family is listed but not run.
defaults: {epochs: 5, batch_size: 64, lr: 1.0e-3, seed: 0}
candidates:
  conv32:                      # today's encoder recipe (results/ppo_vae.md), on these frames
    encoder: {family: conv, latent_dim: 10, width: 32}
    loss: {beta: 0.1}
  conv32_fg10:                 # + the foreground-weighted term (what moves between frames)
    encoder: {family: conv, latent_dim: 10, width: 32}
    loss: {beta: 0.1, recon_weighting: foreground, recon_weight: 10.0}
  conv32_edges5:               # + the edge-weighted term (Sobel magnitude)
    encoder: {family: conv, latent_dim: 10, width: 32}
    loss: {beta: 0.1, recon_weighting: edges, recon_weight: 5.0}
  conv32_ssim:                 # + VAELoss's existing SSIM content term
    encoder: {family: conv, latent_dim: 10, width: 32}
    loss: {beta: 0.1, content_weight: 1.0, content: ssim}
  conv32_fb_anneal:            # free bits 0.25 nats/dim + KL annealed 0 -> 0.1 over 400 steps
    encoder: {family: conv, latent_dim: 10, width: 32}
    loss: {beta: {kind: linear, start: 0.0, end: 0.1, steps: 400}, free_bits: 0.25}
  conv32_lat32_fg10:           # a larger latent, with the foreground term
    encoder: {family: conv, latent_dim: 32, width: 32}
    loss: {beta: 0.1, recon_weighting: foreground, recon_weight: 10.0}
  conv32_edges5_e12:           # more epochs: is training time the lever? (12 instead of 5)
    encoder: {family: conv, latent_dim: 10, width: 32}
    loss: {beta: 0.1, recon_weighting: edges, recon_weight: 5.0}
    epochs: 12
  resnet18:                    # the write-up's family (not run on this CPU, see above)
    encoder: {family: resnet18, latent_dim: 10}
    loss: {beta: 0.1}
    epochs: 10
