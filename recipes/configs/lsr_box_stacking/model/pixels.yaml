# Baseline: the raw pixels in [0, 1], average-pooled by `pool` and flattened. Pooling keeps
# HDBSCAN affordable on CPU (64 px: 12288-D unpooled; pool 4: 16x16x3 = 768-D).
kind: pixels
pool: 4
