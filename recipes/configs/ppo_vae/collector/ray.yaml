# TorchRL's RayCollector (pip install 'trl_staterep[distributed]'); weights synced per batch.
backend: ray
num_collectors: 2
sync: true
num_envs: 1
parallel_envs: false
encoder_device: null
