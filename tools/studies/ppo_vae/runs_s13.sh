#!/usr/bin/env bash
# Issue 15 step 3 (session 13): PPO on the best encoder of the encoder screen, one run at a time.
# Usage: tools/studies/ppo_vae/runs_s13.sh A | frames | encoder | RUN_NAME...
#   A        the queue: frames, encoder, then frozen-s0, frozen-s1, frozen-s2, finetune-s0
#   frames   session 10's frames (collect_s10.py scripted 3319 0, random 18088 0; resumable)
#   encoder [CAND]  CAND (default s13_edges5_long) of results/ppo_vae_encoders_candidates_s13.yaml (conv 32, latent 10,
#            beta 0.1, edges x5, 26 epochs = session 12's) on those frames, linear probe only;
#            its checkpoint is the one encoder=frozen_screen / finetune_screen read ($ENC)
#   RUN_NAME frozen-sN, finetune-sN, finetune-cd-sN (encoder.critic_detach=true) or
#            finetune-lr3e-5-sN (encoder.lr=3e-5): that mode with seed N;
#            cell-b1-sN / cell-b10-sN: frozen PPO on the grid cell latent 10 at beta 1 / 10
#            (the recipe of s13_edges5_long, candidates s13_edges5_long_beta1 / _beta10,
#            trained first if missing). These are step 3's two informative cells: the cells
#            where write-up 001's figure 8 fails (0.11, 0.01) and the probe does not. The
#            write-up's best cell, latent 10 at beta 0.1 (0.54), is frozen-sN.
# Every PPO run: write-up 001's PPO settings (ppo=writeup001: 100k frames, 2048 per batch,
# 10 epochs, minibatch 1024, lr 1e-4), 100 deterministic evaluation episodes per object split,
# one torch thread, resume=true once the run exists. Rerunning is safe: a finished run is skipped (its summary is
# in results/ppo_vae_runs/s13-<name>.json or its run folder), any other continues from its last
# checkpoint. A finished run's summary.json is copied to results/ppo_vae_runs/s13-<name>.json
# with its training-success curve as results/ppo_vae_runs/s13-<name>_success_rate.csv (commit
# both): run folders ($RUNS, git-ignored) do not outlive the machine.
set -u
cd "$(dirname "$0")/../../.."
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 PYTHONPATH=$PWD
PY=${PY:-"nice -n 10 /work/main/.venv/bin/python"}
RUNS=${RUNS:-runs/ppo_vae_s13}
D=datasets/enc10
F="$D/KukaGrasp_scripted_48px_3319_seed0 $D/KukaGrasp_random_48px_18088_seed0"
CANDS=results/ppo_vae_encoders_candidates_s13.yaml
ENC=runs/compare_encoders_s13/s13_edges5_long/encoder.pt
COMMON="num_threads=1 progress=false"
mkdir -p "$RUNS/logs" results/ppo_vae_runs

stamp() { echo "[$(date -u +%FT%TZ) load $(cut -d' ' -f1-3 /proc/loadavg)] $*"; }

frames() {
  for job in "scripted 3319 0" "random 18088 0"; do
    # shellcheck disable=SC2086
    PYTHONPATH=$PWD:$PWD/tools/studies/ppo_vae_encoders $PY \
      tools/studies/ppo_vae_encoders/collect_s10.py $job || exit 1
  done
}

encoder() {  # trains candidate $1 (default s13_edges5_long) once; a stopped one resumes
  local cand=${1:-s13_edges5_long} enc
  enc=runs/compare_encoders_s13/$cand/encoder.pt
  [ -f "$enc" ] && [ -f "$(dirname "$enc")/screen.json" ] && { stamp "encoder done: $enc"; return; }
  stamp "start encoder $cand"
  # shellcheck disable=SC2086
  $PY recipes/compare_encoders.py --frames $F --train $CANDS --only "$cand" \
    --holdout 0.2 --runs runs/compare_encoders_s13 \
    --out "runs/compare_encoders_s13/${cand}_linear.json" \
    >> "$RUNS/logs/encoder_$cand.log" 2>&1 || exit 1
  stamp "end encoder $cand"
}

cand_of() {  # the encoder candidate a run reads
  case "$1" in
    cell-b1-s[0-9]) echo s13_edges5_long_beta1 ;;
    cell-b10-s[0-9]) echo s13_edges5_long_beta10 ;;
    *) echo s13_edges5_long ;;
  esac
}

args_of() {
  case "$1" in
    frozen-s[0-9]) echo "encoder=frozen_screen seed=${1#frozen-s}" ;;
    finetune-s[0-9]) echo "encoder=finetune_screen seed=${1#finetune-s}" ;;
    finetune-cd-s[0-9]) echo "encoder=finetune_screen encoder.critic_detach=true seed=${1#finetune-cd-s}" ;;
    finetune-lr3e-5-s[0-9]) echo "encoder=finetune_screen encoder.lr=3e-5 seed=${1#finetune-lr3e-5-s}" ;;
    cell-b1-s[0-9]) echo "encoder=frozen_screen seed=${1#cell-b1-s}" ;;
    cell-b10-s[0-9]) echo "encoder=frozen_screen seed=${1#cell-b10-s}" ;;
    *) echo "unknown run $1" >&2; return 1 ;;
  esac
}

run() {  # one PPO run by name
  local name=$1 args cand enc
  args=$(args_of "$name") || exit 2
  cand=$(cand_of "$name")
  enc=runs/compare_encoders_s13/$cand/encoder.pt
  if [ -f "results/ppo_vae_runs/s13-$name.json" ] || [ -f "$RUNS/$name/summary.json" ]; then
    stamp "skip $name (done)"; return
  fi
  [ -f "$enc" ] || encoder "$cand"
  # resume=true needs a run to resume (its run.json): a first start passes resume=false.
  local resume=false t0; t0=$(date +%s)
  [ -f "$RUNS/$name/run.json" ] && resume=true
  stamp "start $name (resume=$resume): $args"
  # shellcheck disable=SC2086
  $PY recipes/ppo_vae.py run_name="s13-$name" hydra.run.dir="$RUNS/$name" resume=$resume \
    $COMMON encoder.checkpoint="$enc" $args \
    >> "$RUNS/logs/$name.log" 2>&1
  stamp "end $name rc=$? wall_s=$(( $(date +%s) - t0 ))"
  if [ -f "$RUNS/$name/summary.json" ]; then
    cp "$RUNS/$name/summary.json" "results/ppo_vae_runs/s13-$name.json"
    # the curve too: curves_s13.py draws a run whose folder is gone from this copy
    cp "$RUNS/$name"/csv/*/scalars/train/success_rate.csv "results/ppo_vae_runs/s13-${name}_success_rate.csv"
  fi
}

case "${1:-}" in
  A) frames; encoder; for n in frozen-s0 frozen-s1 frozen-s2 finetune-s0; do run $n; done ;;
  frames) frames ;;
  encoder) encoder "${2:-s13_edges5_long}" ;;
  "") echo "usage: $0 A|frames|encoder|RUN_NAME..." >&2; exit 2 ;;
  *) for n in "$@"; do run "$n"; done ;;
esac
stamp "queue done: $*"
