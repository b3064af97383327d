# The pixel baseline: no encoder stage. `cnn` is SB3's CnnPolicy (NatureCNN shared by actor
# and critic) on pixels scaled to [0, 1]; `mlp` is write-up 001's literal baseline, SB3's
# MlpPolicy on the flattened image (scale_pixels=false feeds raw 0-255 values, as it did).
# Keys and defaults: trl_staterep.configs.NoEncoder (pixel_policy: cnn | mlp, scale_pixels,
# critic_detach: cnn only, stop the critic loss at the shared CNN).
# pixel_policy is the policy's one name everywhere: the make_ppo_models architecture, and
# summary.json's config.pixel_policy (docs/architecture.md, "One vocabulary").
defaults:
  - schema_none
  - _self_
