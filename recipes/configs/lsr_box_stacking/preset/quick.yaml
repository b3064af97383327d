# @package _global_
# End to end in a few minutes on 2 cores: tiny datasets, 1-2 epochs, fewer plans, one seed.
run_name: quick
seeds: [0]
data:
  size: 200
  holdout_size: 100
  image_size: 32
model:
  ae: {epochs: 1}
  vae: {epochs: 2}
  vae_a: {epochs: 2}
  siamese: {epochs: 2}
train:
  batch_size: 32
eval:
  n_pairs: 200
  silhouette_sample_size: 500
  tsne_points: 200
