# Plain autoencoder: deterministic code, no KL term (VAELoss with beta = 0).
# Other keys and defaults: trl_staterep.configs.VAEModel.
defaults:
  - schema_vae
  - _self_

name: ae
encoder:
  stochastic: false
beta: 0.0
deterministic: true
