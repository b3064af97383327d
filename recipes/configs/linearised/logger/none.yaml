# No scalar backend: PNGs, checkpoints and summary.json only.
backends: []
project: trl_staterep
mode: null
group: null
