# Issue 15 step 3: fine-tuning from the best encoder of the encoder screen (see
# frozen_screen.yaml for how to rebuild the checkpoint). The VAE term during PPO is the plain
# VAELoss (beta = vae.beta = 0.1), without the screen's edge-weighted term. The issue's
# variants: encoder.critic_detach=true, and a lower encoder learning rate, e.g. encoder.lr=3e-5.
defaults:
  - schema_finetune
  - _self_
checkpoint: runs/compare_encoders/conv32_edges5_e12/encoder.pt
