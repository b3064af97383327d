#!/bin/bash
# Session 13 (issue 15 step 2): write-up 001's latent x beta grid with the best recipe of the
# screen (s13_edges5_long = s12_edges5_long: conv 32, edges x5) on session 10's frames, one cell
# per process, latent 10 first, then the ends and the middle of the latent axis (10, 2, 100, 25,
# 1000, 1, 5, 3, 4, 7), all three betas of a latent before the next, so a grid stopped early
# still spans both axes. Each cell: E epochs (at most B s of training), then the linear and MLP
# probes on the held-out episodes and a reconstruction grid. Resumable: a finished cell is
# skipped, a stopped one resumes from its last epoch. Before each cell, once queue A's encoder
# exists, its kNN/MLP probe row is made (once).
# Usage: tools/studies/ppo_vae_encoders/grid_s13.sh E B [STOP_HHMM]   (e.g. 2 240 1745)
# Then: python tools/studies/ppo_vae_encoders/s13_grid.py   (table + heat maps)
cd "$(dirname "$0")/../../.."
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 PYTHONPATH=$PWD
PY="nice -n 10 /work/main/.venv/bin/python"
E=${1:?epochs per cell}; B=${2:?training seconds per cell}; STOP=${3:-2400}
F="datasets/enc10/KukaGrasp_scripted_48px_3319_seed0 datasets/enc10/KukaGrasp_random_48px_18088_seed0"
C=results/ppo_vae_encoders_candidates_s13.yaml
R=runs/compare_encoders_s13_grid
ENC=runs/compare_encoders_s13/s13_edges5_long/encoder.pt
mkdir -p $R
probe_best() {  # the retrained best encoder with the kNN / MLP probes (reuses its training)
  local out=results/ppo_vae_encoders/s13/s13_edges5_long.json
  [ -f "$ENC" ] && [ -f runs/compare_encoders_s13/s13_edges5_long/screen.json ] && [ ! -f $out ] || return 0
  echo "== probe s13_edges5_long $(date -u +%T) load $(cut -d' ' -f1-3 /proc/loadavg)"
  $PY recipes/compare_encoders.py --frames $F --train $C --only s13_edges5_long --holdout 0.2 \
    --runs runs/compare_encoders_s13 --figures results/ppo_vae_encoders/s13 --nonlinear knn mlp \
    --out $out 2>&1 | grep --line-buffered "^| s13"
}
for lat in 10 2 100 25 1000 1 5 3 4 7; do for beta in 0.1 1 10; do
  probe_best
  [ "$(date -u +%H%M)" -ge "$STOP" ] && { echo "== stop time $STOP reached"; break 2; }
  cell=grid_lat${lat}_beta${beta}
  [ -f $R/$cell.json ] && continue
  echo "== $cell $(date -u +%T) load $(cut -d' ' -f1-3 /proc/loadavg)"
  $PY recipes/compare_encoders.py --frames $F --train $C --grid s13_edges5_long --grid-epochs $E \
    --grid-budget-s $B --only $cell --holdout 0.2 --runs $R --nonlinear mlp \
    --figures results/ppo_vae_encoders/s13/grid --out $R/$cell.json.tmp 2>&1 \
    | grep --line-buffered "^| grid\|stopping\|Error\|error"
  [ -f $R/$cell.json.tmp ] && mv $R/$cell.json.tmp $R/$cell.json
  echo "== done $cell $(date -u +%T)"
done; done
probe_best
echo "== grid queue done $(date -u +%T)"
