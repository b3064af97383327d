#!/usr/bin/env bash
# Session 12b (issue 15): the supervised nearest-object ceiling at 96 px and at 48 px, on the
# same 500 random-policy episodes (same seeds, so the same layouts and trajectories) and the
# same 100 extra probe episodes (seed 50000). One process at a time; each run resumes from its
# per-epoch checkpoint in /work/ceil15_data/runs_<size>px, and a finished one is skipped.
set -euo pipefail
cd "$(dirname "$0")/../../.."
export PYTHONPATH=$PWD OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
PY="nice -n 10 /work/main/.venv/bin/python"
OUT=results/ppo_vae_encoders/s12b
D96=/work/ceil15_data
D48=/work/wt-enc15/datasets/enc10
run() {  # size frames extra
  [ -f "$OUT/ceil_$1px.json" ] && grep -q supervised "$OUT/ceil_$1px.json" && return 0
  echo "== $1 px $(date -u +%T) load $(cut -d' ' -f1-3 /proc/loadavg)"
  $PY tools/studies/ppo_vae_encoders/ceilings.py --frames "$2" --extra "$3" \
    --episodes 500 --extra-episodes 100 --pca --nonlinear --supervised --epochs 20 \
    --runs "/work/ceil15_data/runs_$1px" --out "$OUT/ceil_$1px.json"
  echo "== $1 px done $(date -u +%T) load $(cut -d' ' -f1-3 /proc/loadavg)"
}
run 96 $D96/KukaGrasp_random_96px_10500_seed0 $D96/KukaGrasp_random_96px_2100_seed50000
run 48 $D48/KukaGrasp_random_48px_18088_seed0 $D48/KukaGrasp_random_48px_3600_seed50000
# the layouts half, at 48 px: all 862 episodes (1.7x the layouts) and the first 250 (0.5x);
# the same split rule, so each has its own held-out last 20 % of episodes
for E in 862 250; do
  f=$OUT/ceil_48px_ep$E.json
  [ -f "$f" ] && grep -q supervised "$f" && continue
  echo "== 48 px, $E episodes $(date -u +%T) load $(cut -d' ' -f1-3 /proc/loadavg)"
  $PY tools/studies/ppo_vae_encoders/ceilings.py --frames $D48/KukaGrasp_random_48px_18088_seed0 \
    --extra $D48/KukaGrasp_random_48px_3600_seed50000 --episodes $E --extra-episodes 100 \
    --pca --nonlinear --supervised --epochs 20 --runs "/work/ceil15_data/runs_48px_ep$E" --out "$f"
  echo "== done $(date -u +%T) load $(cut -d' ' -f1-3 /proc/loadavg)"
done
