# Siamese contrastive encoder (write-up 002, eq. 5): margin 0.5 on squared L2, 12-D, no decoder.
kind: encoder
epochs: 20
objective:
  name: siamese
  loss: contrastive
  encoder:
    family: siamese         # MaxPool 2 -> Conv 4x4 -> Conv 4x4 -> MaxPool 7 -> FC(12, relu)
    latent_dim: 12
    # ceil: the last MaxPool keeps its partial window, so the net sees the whole 64 px image.
    # The write-up's floor pooling drops pixels 54-63 here, which cut through the right box
    # column (its 256 px net sees 0-249); D_f, 3 paired seeds: 95.4 +- 7.8 % "all" against
    # 82.7 +- 11.6 (results/lsr_box_stacking.md, "Siamese field of view").
    pool: ceil
    stochastic: false
  form: writeup
  margin: 0.5
