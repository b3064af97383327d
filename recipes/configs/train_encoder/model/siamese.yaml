# Siamese contrastive encoder (write-up 002, eq. 5): no decoder. Needs data=box_stacking.
name: siamese
loss: contrastive
encoder:
  family: siamese            # MaxPool -> 2 conv 4x4 -> MaxPool -> FC(12, relu)
  latent_dim: 12
  stochastic: false
  width: null               # null: the family's default (conv 32, resnet18 64, mlp 256)
  depth: null               # null: the family's default (conv: down to <= 4 px)
form: writeup                # eq. 5 (margin 0.5); hadsell = follow-up code (normalised, margin 1)
margin: null                 # null: 0.5 (writeup) / 1.0 (hadsell)
normalize: null              # null: false (writeup) / true (hadsell)
