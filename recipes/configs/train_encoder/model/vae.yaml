# VAE / beta-VAE (write-ups 001, 002): reconstruction + beta * KL on a Gaussian code.
name: vae
loss: vae
encoder:
  family: auto               # conv for images, mlp for state vectors (or resnet18)
  latent_dim: 32
  stochastic: true
  width: null               # null: the family's default (conv 32, resnet18 64, mlp 256)
  depth: null               # null: the family's default (conv: down to <= 4 px)
# A number or a schedule, e.g. write-up 002's warm-up {kind: linear, start: 0.0, end: 1.5, steps: 2000}
beta: 1.0
deterministic: false
likelihood: null             # from the decoder: bernoulli for images, gaussian for vectors
variance: 0.05
content_weight: 0.0
content: ssim
