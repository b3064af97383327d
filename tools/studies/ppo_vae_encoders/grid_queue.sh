#!/bin/bash
# After the candidate queue: the longer run, then write-up 001's grid cell by cell (2 epochs,
# latent 10 first) until 20:46 UTC, then the heat map over the finished cells.
cd /work/wt-encoders
while kill -0 $(cat runs/screen_queue.pid) 2>/dev/null; do sleep 10; done
runs/screen_queue.sh conv32_edges5_e12
F="datasets/enc/KukaGrasp_scripted_48px_2000_seed0 datasets/enc/KukaGrasp_random_48px_10000_seed0"
ARGS="--frames $F --train results/ppo_vae_encoders_candidates.yaml --holdout 0.2 --runs runs/compare_encoders --grid conv32_edges5 --grid-epochs 2"
done_cells=""
for lat in 10 2 100 25 1000 1 5 3 4 7; do for beta in 0.1 1 10; do
  [ $(date -u +%H%M) -ge 2046 ] && break 2
  cell=grid_lat${lat}_beta${beta}
  echo "== $cell $(date -u +%T)"
  OMP_NUM_THREADS=1 PYTHONPATH=$PWD nice -n 10 /work/main/.venv/bin/python recipes/compare_encoders.py $ARGS --only $cell --out runs/compare_encoders/grid/$cell.json 2>&1 | grep "^| grid"
  done_cells="$done_cells $cell"
done; done
echo "== heatmap $(date -u +%T):$done_cells"
OMP_NUM_THREADS=1 PYTHONPATH=$PWD nice -n 10 /work/main/.venv/bin/python recipes/compare_encoders.py $ARGS --only $done_cells --figures results/ppo_vae_encoders/grid --heatmap results/ppo_vae_encoders_grid.png --out results/ppo_vae_encoders_grid.json 2>&1 | grep -v "it/s\|encode:"
echo "== all done $(date -u +%T)"
