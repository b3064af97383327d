# Issue 15 step 3: fine-tuning from the best encoder of the encoder screen (see
# frozen_screen.yaml for how to rebuild the checkpoint: tools/studies/ppo_vae/runs_s13.sh
# frames, then encoder). The VAE term during PPO is the plain VAELoss (beta = vae.beta = 0.1),
# without the screen's edge-weighted term. The issue's variants: encoder.critic_detach=true,
# and a lower encoder learning rate, e.g. encoder.lr=3e-5 (runs_s13.sh finetune-cd-sN,
# finetune-lr3e-5-sN).
defaults:
  - schema_finetune
  - _self_
checkpoint: runs/compare_encoders_s13/s13_edges5_long/encoder.pt
