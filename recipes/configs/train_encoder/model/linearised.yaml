# Linearised latent space (write-up 000, Algorithm 1): encode start and goal, interpolate,
# decode every intermediate frame; one reconstruction term. Needs data=point_mass_trajectories.
# Keys and defaults: trl_staterep.configs.LinearisedModel (encoder: family auto = mlp for
# states, conv for pixels; latent 8 -- the write-up used 2-16 for states, >= intrinsic dim 4 +
# 1-2, and 64 for images; method lerp | slerp; include_endpoints false, as Algorithm 1;
# likelihood null = gaussian (variance 0.05) for states, bernoulli for images; the write-up
# added a content loss for images: content_weight).
defaults:
  - schema_linearised
  - _self_
