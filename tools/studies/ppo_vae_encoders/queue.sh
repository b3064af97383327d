#!/bin/bash
# One candidate at a time (nice, 1 thread); each finished row is in runs/compare_encoders/<name>/screen.json
cd /work/wt-encoders
F="datasets/enc/KukaGrasp_scripted_48px_2000_seed0 datasets/enc/KukaGrasp_random_48px_10000_seed0"
for c in "$@"; do
  echo "== $c $(date -u +%T)"
  OMP_NUM_THREADS=1 PYTHONPATH=$PWD nice -n 10 /work/main/.venv/bin/python recipes/compare_encoders.py \
    --frames $F --train results/ppo_vae_encoders_candidates.yaml --only $c --holdout 0.2 \
    --runs runs/compare_encoders --figures results/ppo_vae_encoders --out runs/compare_encoders/$c.json 2>&1 | grep -v "it/s\|encode:"
  echo "== done $c $(date -u +%T)"
done
