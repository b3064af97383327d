#!/bin/bash
# Session 12: each candidate of results/ppo_vae_encoders_candidates_s12.yaml, one at a time
# (nice, 1 thread; resumable: a finished one is reused, a killed one resumes from its last
# epoch), each probed on the held-out episodes right after its training, with the linear
# probe and the kNN / MLP probes (--nonlinear).
# Usage: tools/studies/ppo_vae_encoders/queue_s12.sh [candidate ...]
cd "$(dirname "$0")/../../.."
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 PYTHONPATH=$PWD
PY="nice -n 10 /work/main/.venv/bin/python"
F="datasets/enc10/KukaGrasp_scripted_48px_3319_seed0 datasets/enc10/KukaGrasp_random_48px_18088_seed0"
C=results/ppo_vae_encoders_candidates_s12.yaml
ARGS="--frames $F --train $C --holdout 0.2 --runs runs/compare_encoders_s12 --figures results/ppo_vae_encoders/s12 --nonlinear knn mlp"
[ $# -gt 0 ] || set -- s12_edges5_long s12_resnet16_edges5 s12_edges5_fb_anneal_long
for c in "$@"; do
  echo "== $c $(date -u +%T) load $(cut -d' ' -f1-3 /proc/loadavg)"
  $PY recipes/compare_encoders.py $ARGS --only $c --out runs/compare_encoders_s12/$c.json 2>&1 | grep --line-buffered -v "it/s\|encode:"
  echo "== done $c $(date -u +%T) load $(cut -d' ' -f1-3 /proc/loadavg)"
done
