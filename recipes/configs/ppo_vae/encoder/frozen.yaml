# PPO on a fixed encoder's latents: an EncoderTransform on the env writes `latent` (the
# Gaussian head's mean, never a sample) after every reset and step.
# Keys and defaults: trl_staterep.configs.FrozenEncoder (checkpoint: an existing encoder.pt,
# which skips stages 1-2; keep_pixels: keep the images beside the latents for image strips).
defaults:
  - schema_frozen
  - _self_
