# Joint fine-tuning: the (pre-trained) encoder is the shared module of the actor and critic
# (ActorValueOperator) and is trained by the PPO loss plus the VAE loss on the same minibatch.
# Keys and defaults: trl_staterep.configs.FinetuneEncoder (checkpoint: an encoder.pt with its
# decoder; critic_detach: only the policy and VAE losses train the encoder; aux_weight 1e-3:
# the VAE loss is a per-image sum of ~10^3 nats, the PPO terms O(1); lr: null = ppo.lr;
# freeze_batchnorm; keep_pixels).
defaults:
  - schema_finetune
  - _self_
