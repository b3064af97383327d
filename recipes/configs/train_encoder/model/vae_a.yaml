# VAE-A (write-up 002, eq. 3-4): beta-VAE on both images of a pair + gamma * action loss.
# Needs pair data (data=box_stacking).
# Keys and defaults: trl_staterep.configs.VAEAModel (latent 12; margin auto = d_m, the mean
# action-pair L1 distance under a reference beta-VAE (write-up 002: 13-15), read from
# margin_reference, an encoder.pt or a train_encoder run folder; gamma 0 for the first tenth of
# train.epochs (warmup_fraction 0.1; write-up 002: 50 of 500 epochs), then 40 -> 100 over the
# rest, reaching 100 in the last epoch, advancing per epoch (schedule_unit); distance l1 on
# the means, as the write-up (the follow-up code: l1_squared on samples)).
defaults:
  - schema_vae_a
  - _self_
