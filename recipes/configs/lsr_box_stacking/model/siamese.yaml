# Siamese contrastive encoder (write-up 002, eq. 5): margin 0.5 on squared L2, 12-D, no decoder.
kind: encoder
epochs: 20
objective:
  name: siamese
  loss: contrastive
  encoder:
    family: siamese         # MaxPool 2 -> Conv 4x4 -> Conv 4x4 -> MaxPool 7 -> FC(12, relu)
    latent_dim: 12
    stochastic: false
  form: writeup
  margin: 0.5
