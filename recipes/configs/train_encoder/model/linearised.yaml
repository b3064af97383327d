# Linearised latent space (write-up 000, Algorithm 1): encode start and goal, interpolate,
# decode every intermediate frame; one reconstruction term. Needs data=point_mass_trajectories.
name: linearised
loss: linearised
encoder:
  family: auto               # mlp for states (data.frame_key=observation), conv for pixels
  latent_dim: 8              # write-up: 2-16 for states (>= intrinsic dim 4 + 1-2), 64 for images
  stochastic: false
  width: null               # null: the family's default (conv 32, resnet18 64, mlp 256)
  depth: null               # null: the family's default (conv: down to <= 4 px)
method: lerp                 # or slerp
include_endpoints: false     # Algorithm 1 reconstructs the intermediate frames only
beta: 0.0
deterministic: true
likelihood: null             # gaussian (variance 0.05) for states, bernoulli for images
variance: 0.05
content_weight: 0.0          # the write-up added a content loss for images
content: ssim
