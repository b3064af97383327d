# SB3 PPO defaults with write-up 001's overrides (learning_rate 1e-4, batch_size 1024).
total_frames: 100000
frames_per_batch: 2048       # SB3 n_steps
minibatch_size: 1024         # SB3 batch_size
epochs: 10
gamma: 0.99
gae_lambda: 0.95
clip_epsilon: 0.2
lr: 1.0e-4
adam_eps: 1.0e-5
weight_decay: 0.0
max_grad_norm: 0.5
entropy_coeff: 0.0
critic_coeff: 0.5
loss_critic_type: l2
normalize_advantage: true
clip_value: null
anneal_lr: false
anneal_clip_epsilon: false
checkpoint_every: 5          # batches between PPO checkpoints
hidden_sizes: [64, 64]       # MLP heads (SB3 MlpPolicy)
activation: tanh
