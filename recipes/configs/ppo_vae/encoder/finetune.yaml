# Joint fine-tuning: the (pre-trained) encoder is the shared module of the actor and critic
# (ActorValueOperator) and is trained by the PPO loss plus the VAE loss on the same minibatch.
mode: finetune
checkpoint: null             # an existing encoder.pt with its decoder (skips stages 1-2)
pixel_policy: cnn            # unused in this mode
scale_pixels: true           # unused in this mode
critic_detach: false         # true: only the policy and VAE losses train the encoder
# The VAE loss is a per-image sum over 48x48x3 Bernoulli NLLs (about 10^3 nats) while the
# PPO terms are O(1): 1e-3 puts them on one scale. 0 trains the encoder by PPO alone.
aux_weight: 1.0e-3
lr: null                     # encoder (and decoder) learning rate; null: ppo.lr
freeze_batchnorm: true       # keep batch-norm statistics from pre-training
keep_pixels: true
