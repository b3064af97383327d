# Siamese contrastive encoder, write-up 002: 12-D, no decoder. Since session 10 the study's default
# is the write-up's layers with three changes, each measured in results/lsr_box_stacking.md:
#   pool: ceil               MaxPool(7x7) with a last partial window, so at 64 px the net sees the whole
#                            image (as the write-up's 256 px net does; floor pooling drops pixels 54-63,
#                            the right box column)
#   output_activation: none  a linear FC(12) (the write-up writes FC(12, relu); methods.md FC(12)): ReLU
#                            codes near the origin fragment under HDBSCAN
#   normalize + hadsell, 1.0 the follow-up code's form: the embedding itself L2-normalised, Hadsell loss
#                            with margin 1 (the write-up's eq. 5 with margin 0.5: form: writeup, margin: 0.5)
# The write-up's net and loss exactly: encoder {pool: flatten, output_activation: relu, normalize: false},
# form: writeup, margin: 0.5 (the rows of sessions 6-9): `model@model.siamese=siamese_writeup`.
kind: encoder
epochs: 20
objective:
  name: siamese
  loss: contrastive
  encoder:
    family: siamese         # MaxPool 2 -> Conv 4x4 -> Conv 4x4 -> MaxPool 7 -> FC(12)
    latent_dim: 12
    stochastic: false
    pool: ceil
    output_activation: none
    normalize: true
  form: hadsell
  margin: 1.0
