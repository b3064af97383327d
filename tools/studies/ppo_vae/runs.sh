#!/usr/bin/env bash
# The runs behind results/ppo_vae.md. Usage: tools/studies/ppo_vae/runs.sh A|B|RUN_NAME...  (two queues,
# one core each: taskset -c 0 nice -n 5 tools/studies/ppo_vae/runs.sh A & taskset -c 1 ... B &; or
# named runs, e.g. tools/studies/ppo_vae/runs.sh finetune-s1 mlp-s0; a run named none-sN, mlp-sN,
# frozen-sN or finetune-sN is that mode with seed N).
# Every run: write-up 001 PPO defaults (100k frames, 2048/batch, 10 epochs, minibatch 1024,
# lr 1e-4), 100 deterministic evaluation episodes per object split, one torch thread.
# Rerunning a queue is safe: a finished run is skipped, any other continues from its last
# checkpoint (resume=true; a run without one starts afresh). A finished run's summary.json is
# copied to results/ppo_vae_runs/<name>.json (committed), because run folders are not kept in
# git and do not outlive the machine; a run with that file counts as finished.
# Frozen / finetune share one encoder: a conv VAE (latent 10, beta 0.1, seed 0) on 15k frames
# of the scripted grasp policy (write-up 001: ResNet-18 on ~111k frames), trained by the run
# `vae` (stop_after=encoder). Sessions 1-2 trained it inside frozen-s0 with the same settings
# and seed; those run folders (none-s0, frozen-s0/1/2) were lost with the machine before
# summaries were kept in results/, so they are listed in DONE_EARLIER and not rerun.
set -u
cd "$(dirname "$0")/.."
PY=${PY:-python}
COMMON="num_threads=1 progress=false resume=true"
VAE="frames.policy=scripted frames.size=15000 vae.family=conv vae.width=32 vae.epochs=6"
ENC=runs/ppo_vae/results-vae/encoder/encoder.pt
DONE_EARLIER=" none-s0 frozen-s0 frozen-s1 frozen-s2 "
mkdir -p runs/logs results/ppo_vae_runs
finished() {  # the encoder run counts only while its encoder is on disk: the others need it
  if [ "$1" = vae ]; then [ -f "$ENC" ] && [ -f runs/ppo_vae/results-vae/summary.json ]; return; fi
  [ -f "results/ppo_vae_runs/$1.json" ] || [ -f "runs/ppo_vae/results-$1/summary.json" ] \
    || [[ "$DONE_EARLIER" == *" $1 "* ]]
}
run() {  # name, args...
  local name=$1; shift
  if finished "$name"; then echo "skip $name (done)"; return; fi
  echo "[$(date -u +%FT%TZ)] start $name: $*"
  local t0=$(date +%s)
  $PY recipes/ppo_vae.py run_name="results-$name" $COMMON "$@" >> "runs/logs/$name.log" 2>&1
  local rc=$?
  echo "[$(date -u +%FT%TZ)] end $name rc=$rc wall_s=$(( $(date +%s) - t0 ))"
  if [ -f "runs/ppo_vae/results-$name/summary.json" ]; then
    cp "runs/ppo_vae/results-$name/summary.json" "results/ppo_vae_runs/$name.json"
  fi
}
wait_for_encoder() { while ! finished vae; do sleep 30; done; }
# name -> arguments; runs that read the shared encoder wait for the `vae` run first.
args_of() {
  case "$1" in
    vae) echo "encoder=frozen seed=0 stop_after=encoder $VAE" ;;
    none-s[0-9]) echo "encoder=none seed=${1#none-s}" ;;
    mlp-s[0-9]) echo "encoder=none encoder.pixel_policy=mlp encoder.scale_pixels=false seed=${1#mlp-s}" ;;
    frozen-s[0-9]) echo "encoder=frozen seed=${1#frozen-s} encoder.checkpoint=$ENC" ;;
    finetune-s[0-9]) echo "encoder=finetune seed=${1#finetune-s} encoder.checkpoint=$ENC" ;;
    *) echo "unknown run $1" >&2; return 1 ;;
  esac
}
queue() {  # run names, in order
  for name in "$@"; do
    args=$(args_of "$name") || exit 2
    case "$name" in frozen-*|finetune-*) wait_for_encoder ;; esac
    # shellcheck disable=SC2086
    run "$name" $args
  done
}
case "${1:-}" in
  A) queue vae finetune-s0 finetune-s1 ;;
  B) queue mlp-s0 finetune-s2 ;;
  "") echo "usage: $0 A|B|RUN_NAME..." >&2; exit 2 ;;
  *) queue "$@" ;;
esac
