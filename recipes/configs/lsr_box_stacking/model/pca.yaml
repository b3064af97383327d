# Baseline: PCA (scikit-learn) of the training observations' pixels to a 12-D code.
kind: pca
latent_dim: 12
pool: 2                     # average-pool the pixels first (64 px -> 32x32x3 = 3072-D)
whiten: false
