# The Siamese exactly as write-up 002 writes it (Appendix 5.1 and eq. 5), the study's default of
# sessions 6-9: floor pooling (at 64 px the net does not see pixels 54-63), FC(12, relu), and the
# contrastive loss with margin 0.5 on the squared L2 distance. The default `siamese.yaml` differs in
# the three ways it lists (measured in results/lsr_box_stacking.md). Select it in place of the
# default, into a run folder of its own (the cells keep the model's key):
#   python recipes/lsr_box_stacking.py model@model.siamese=siamese_writeup run_name=siamese_writeup
kind: encoder
epochs: 20
objective:
  name: siamese
  loss: contrastive
  encoder:
    family: siamese         # MaxPool 2 -> Conv 4x4 -> Conv 4x4 -> MaxPool 7 -> FC(12, relu)
    latent_dim: 12
    stochastic: false
    pool: flatten
    output_activation: relu
    normalize: false
  form: writeup
  margin: 0.5
