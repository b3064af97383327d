# Baseline: a plain (deterministic) autoencoder, 12-D code, no KL term.
kind: encoder
epochs: 10
objective:
  name: ae
  loss: vae
  encoder:
    family: conv
    latent_dim: 12
    stochastic: false
  beta: 0.0
  deterministic: true
