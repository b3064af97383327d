# SB3 PPO defaults with write-up 001's overrides (learning_rate 1e-4, batch_size 1024): those
# are trl_staterep.rl.ppo.PPOConfig's own defaults, and this node is a PPOConfig
# (trl_staterep.configs.PPONode, which adds the MLP heads: hidden_sizes [64, 64], tanh). Its
# critic detach, collector, device, seed and success threshold come from encoder.critic_detach,
# collector.*, device, seed and env.success_threshold. Only this recipe's choices are here.
checkpoint_every: 5          # batches between PPO checkpoints
# collector: lean (PPOConfig's default): trl_staterep.rl.lean.LeanCollector, TorchRL's
# Collector's batches bit for bit, faster; stacks it does not mirror (cnn / finetune policies,
# collector.backend=process|ray) fall back to the Collector. ppo.collector=torchrl forces it.
