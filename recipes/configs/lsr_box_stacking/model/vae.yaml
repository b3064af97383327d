# beta-VAE (write-up 002): 12-D Gaussian code, beta scheduled 0 -> 1.5 over training.
# (Write-up: 500 epochs of a ResNet at 256 px; here a conv net at 64 px for a CPU budget.)
kind: encoder
epochs: 10
objective:
  name: vae
  loss: vae
  encoder:
    family: conv
    latent_dim: 12
    stochastic: true
  beta: {kind: linear, start: 0.0, end: 1.5, steps: null}   # steps null: over all epochs
  schedule_unit: epoch
