# VAE-A (write-up 002, eq. 3-4): beta-VAE on both images of a pair + gamma * action loss.
# Needs pair data (data=box_stacking).
name: vae_a
loss: vae_a
encoder:
  family: auto
  latent_dim: 12
  stochastic: true
  width: null               # null: the family's default (conv 32, resnet18 64, mlp 256)
  depth: null               # null: the family's default (conv: down to <= 4 px)
beta: 1.0
# d_m: a number, or auto = the mean action-pair L1 distance under a reference beta-VAE
# (write-up 002: 13-15), read from margin_reference (encoder.pt or a train_encoder run folder).
margin: auto
margin_reference: null
# Write-up 002: gamma 0 for a 50-epoch warm-up, then 40 -> 100 (here over 50 epochs).
gamma:
  kind: linear
  start: 40.0
  end: 100.0
  steps: 50
  delay: 50
  before: 0.0
schedule_unit: epoch         # gamma and beta advance per epoch
distance: l1                 # write-up: L1 on the means (follow-up code: l1_squared on samples)
"on": mean
likelihood: null
variance: 0.05
deterministic: false
content_weight: 0.0
content: ssim
