# The pixel baseline: no encoder stage. `cnn` is SB3's CnnPolicy (NatureCNN shared by actor
# and critic) on pixels scaled to [0, 1]; `mlp` is write-up 001's literal baseline, SB3's
# MlpPolicy on the flattened image (scale_pixels=false feeds raw 0-255 values, as it did).
mode: none
checkpoint: null
pixel_policy: cnn            # cnn | mlp
scale_pixels: true
critic_detach: false         # cnn: stop the critic loss at the shared CNN
aux_weight: 0.0
lr: null
freeze_batchnorm: true
keep_pixels: true
