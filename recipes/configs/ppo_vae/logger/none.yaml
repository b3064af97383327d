# No scalar backend: PNGs, checkpoints and summary.json only.
backends: []
