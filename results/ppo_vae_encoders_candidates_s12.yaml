# Issue 15 step 1, session 12: the untried candidates at the issue's target cell (latent 10,
# beta 0.1), on session 10's frames recollected (tools/studies/ppo_vae_encoders/collect_s10.py
# with session 10's seeds and counts: scripted 3,319, random 18,088). The baseline
# `s12_edges5_long` is session 10's best recipe (`s10_conv32_edges5_long`, the same spec),
# trained again since its checkpoint was not kept.
# `epochs` is a ceiling; `stop` ends training at a plateau (best loss of the last 3 epochs
# < 0.1 % below the best before them) or when the time budget is spent (2-core shared CPU).
defaults: {epochs: 5, batch_size: 64, lr: 1.0e-3, seed: 0}
candidates:
  s12_edges5_long:             # = s10_conv32_edges5_long (conv 32, edges x5, until a plateau)
    encoder: {family: conv, latent_dim: 10, width: 32}
    loss: {beta: 0.1, recon_weighting: edges, recon_weight: 5.0}
    epochs: 100
    stop: {plateau: 0.001, patience: 3, budget_s: 1500}
  s12_resnet16_edges5:         # the write-up's family (ResNet-18 layout, 4 stages of 2 basic
    encoder: {family: resnet18, latent_dim: 10, width: 16}   # blocks), at width 16: the
    loss: {beta: 0.1, recon_weighting: edges, recon_weight: 5.0}   # smallest that keeps all
    epochs: 12                 # 4 stages and fits ~15 min here (0.27 s a batch of 64, load ~1)
    stop: {plateau: 0.001, patience: 3, budget_s: 900}
  s12_edges5_fb_anneal_long:   # free bits 0.25 nats/dim + KL annealed 0 -> 0.1 over the first
    encoder: {family: conv, latent_dim: 10, width: 32}   # ~4 epochs (1,000 steps), with the
    loss: {beta: {kind: linear, start: 0.0, end: 0.1, steps: 1000}, free_bits: 0.25,
           recon_weighting: edges, recon_weight: 5.0}    # edges term, up to session 10's length
    epochs: 100
    stop: {plateau: 0.001, patience: 3, budget_s: 720}
  s12_edges5_dec64_long:       # what the ceilings suggest: the supervised 10-D code of this
    encoder: {family: conv, latent_dim: 10, width: 32, decoder_width: 64}   # encoder holds the
    loss: {beta: 0.1, recon_weighting: edges, recon_weight: 5.0}   # arm (xy 0.98, height 0.93)
    epochs: 100                # and the VAE's does not: a decoder of twice the width behind
    stop: {plateau: 0.001, patience: 3, budget_s: 720}   # the same encoder
