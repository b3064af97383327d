#!/bin/bash
# Session 10: each candidate of results/ppo_vae_encoders_candidates_s10.yaml, one at a time
# (nice, 1 thread; resumable: a finished one is reused, a killed one resumes from its last
# epoch), then one probe pass over the finished ones and the PCA reference rows.
# Usage: tools/studies/ppo_vae_encoders/queue_s10.sh [candidate ...]
cd "$(dirname "$0")/../../.."
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 PYTHONPATH=$PWD
PY="nice -n 10 /work/main/.venv/bin/python"
F="datasets/enc10/KukaGrasp_scripted_48px_20000_seed0 datasets/enc10/KukaGrasp_random_48px_50000_seed0"
C=results/ppo_vae_encoders_candidates_s10.yaml
ARGS="--frames $F --train $C --holdout 0.2 --runs runs/compare_encoders_s10 --figures results/ppo_vae_encoders/s10"
[ $# -gt 0 ] || set -- s10_conv32_edges5_long s10_conv64_edges5
for c in "$@"; do
  echo "== $c $(date -u +%T) load $(cut -d' ' -f1-3 /proc/loadavg)"
  $PY recipes/compare_encoders.py $ARGS --only $c --out runs/compare_encoders_s10/$c.json 2>&1 | grep -v "it/s\|encode:"
  echo "== done $c $(date -u +%T) load $(cut -d' ' -f1-3 /proc/loadavg)"
done
