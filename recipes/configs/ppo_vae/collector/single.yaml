# One collector in this process, one env.
backend: direct              # direct | process | ray
num_collectors: 1
sync: true
num_envs: 1                  # env copies per collector (SerialEnv/ParallelEnv when > 1)
parallel_envs: false
encoder_device: null         # where the frozen EncoderTransform runs (null: cpu)
