# VAE-A (write-up 002, eq. 3-4): beta-VAE + gamma * action loss, L1 on the means.
# gamma: 0 for a warm-up, then 40 -> 100 (write-up: 50 warm-up epochs of 500, i.e. 10 %);
# d_m: auto = the mean action-pair L1 distance under this dataset's and seed's beta-VAE cell
# (write-up: 13.3, 12.9, 14.5, 14.7), or a number.
kind: encoder
epochs: 10
warmup_fraction: 0.1        # used where gamma.delay / gamma.steps are null
objective:
  name: vae_a
  loss: vae_a
  encoder:
    family: conv
    latent_dim: 12
    stochastic: true
  beta: {kind: linear, start: 0.0, end: 1.5, steps: null}
  gamma: {kind: linear, start: 40.0, end: 100.0, steps: null, delay: null, before: 0.0}
  margin: auto
  distance: l1
  "on": mean
  schedule_unit: epoch
