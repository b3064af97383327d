# One collector in this process, one env: trl_staterep.configs.CollectorConfig's defaults
# (backend: direct | process | ray; num_envs: env copies per collector, SerialEnv/ParallelEnv
# when > 1; encoder_device: where the frozen EncoderTransform runs, null = cpu).
