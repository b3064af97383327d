# PPO on a fixed encoder's latents: an EncoderTransform on the env writes `latent` (the
# Gaussian head's mean, never a sample) after every reset and step.
mode: frozen
checkpoint: null             # an existing encoder.pt (skips stages 1-2)
pixel_policy: cnn            # unused in this mode
scale_pixels: true           # unused in this mode
critic_detach: false         # unused in this mode
aux_weight: 0.0              # unused in this mode
lr: null                     # unused in this mode
freeze_batchnorm: true       # unused in this mode
keep_pixels: true            # keep the images beside the latents (image strips)
