# TorchRL's RayCollector (pip install 'trl_staterep[distributed]'); weights synced per batch.
backend: ray
num_collectors: 2
