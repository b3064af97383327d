# Siamese contrastive encoder (write-up 002, eq. 5): no decoder. Needs data=box_stacking.
# Keys and defaults: trl_staterep.configs.ContrastiveModel (encoder: family siamese =
# MaxPool -> 2 conv 4x4 -> MaxPool -> FC(12, relu); form writeup = eq. 5, margin 0.5, or
# hadsell = the follow-up code, normalised, margin 1; margin and normalize null: the form's).
defaults:
  - schema_contrastive
  - _self_
