# @package _global_
# Item 5 alone (results/linearised.md, section 5): PPO on PointMassPush under seven rewards,
# 3 seeds, 150k frames per run, 16 env copies, the policy seeing the state, the goal and the
# relative vectors. The latent reward model (the linearised state model of seed ${seed}) is
# trained on first use (data stage: the expert trajectories). The 21 runs: 63 min measured at load 4-6.
run_name: rl-seed${seed}
stages: [data, rl, report]
rl:
  rewards: [latent_potential, latent_distance, sparse, dense, sparse+latent_potential,
            sparse+latent_distance, push]
  seeds: [0, 1, 2]
  policy_input: relative
  push_target: behind
  num_envs: 16
  eval_every: 5
  ppo:
    total_frames: 150000
