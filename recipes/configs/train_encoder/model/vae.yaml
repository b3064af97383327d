# VAE / beta-VAE (write-ups 001, 002): reconstruction + beta * KL on a Gaussian code.
# Keys and defaults: trl_staterep.configs.VAEModel (encoder: family auto = conv for images,
# mlp for state vectors, latent 32, stochastic; beta 1.0, a number or a schedule, e.g. write-up
# 002's warm-up {kind: linear, start: 0.0, end: 1.5, steps: 2000}; likelihood null = from the
# decoder; variance 0.05; content_weight 0 / content ssim).
defaults:
  - schema_vae
  - _self_
