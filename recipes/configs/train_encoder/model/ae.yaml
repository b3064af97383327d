# Plain autoencoder: deterministic code, no KL term (VAELoss with beta = 0).
name: ae
loss: vae
encoder:
  family: auto               # conv for images, mlp for state vectors (or resnet18)
  latent_dim: 32
  stochastic: false
  width: null               # null: the family's default (conv 32, resnet18 64, mlp 256)
  depth: null               # null: the family's default (conv: down to <= 4 px)
beta: 0.0
deterministic: true
likelihood: null             # from the decoder: bernoulli for images, gaussian for vectors
variance: 0.05               # gaussian likelihood's fixed variance (states)
content_weight: 0.0          # > 0 adds an SSIM / feature content term (images)
content: ssim
