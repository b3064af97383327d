#!/usr/bin/env bash
# The runs behind results/ppo_vae.md. Usage: results/ppo_vae_runs.sh A|B  (two queues, one core each:
#   taskset -c 0 nice -n 5 results/ppo_vae_runs.sh A & taskset -c 1 nice -n 5 results/ppo_vae_runs.sh B &)
# Every run: write-up 001 PPO defaults (100k frames, 2048/batch, 10 epochs, minibatch 1024,
# lr 1e-4), 100 deterministic evaluation episodes per object split, one torch thread.
# Rerunning a queue is safe: a run with a summary.json is skipped, any other continues from its
# last checkpoint (resume=true; a run without one starts afresh).
# Frozen / finetune share one encoder: a conv VAE (latent 10, beta 0.1) trained in frozen-s0
# on 15k frames of the scripted grasp policy (write-up 001: ResNet-18 on ~111k frames).
set -u
cd "$(dirname "$0")/.."
PY=${PY:-python}
COMMON="num_threads=1 progress=false resume=true"
VAE="frames.policy=scripted frames.size=15000 vae.family=conv vae.width=32 vae.epochs=6"
ENC=runs/ppo_vae/results-frozen-s0/encoder/encoder.pt
run() {  # name, args...
  local name=$1; shift
  if [ -f "runs/ppo_vae/results-$name/summary.json" ]; then echo "skip $name (done)"; return; fi
  echo "[$(date -u +%FT%TZ)] start $name: $*"
  local t0=$(date +%s)
  $PY recipes/ppo_vae.py run_name="results-$name" $COMMON "$@" >> "runs/logs/$name.log" 2>&1
  echo "[$(date -u +%FT%TZ)] end $name rc=$? wall_s=$(( $(date +%s) - t0 ))"
}
wait_for_encoder() { while [ ! -f "$ENC" ]; do sleep 30; done; }
mkdir -p runs/logs
case "$1" in
  A)
    run frozen-s0 encoder=frozen seed=0 $VAE
    run frozen-s1 encoder=frozen seed=1 encoder.checkpoint=$ENC
    run finetune-s0 encoder=finetune seed=0 encoder.checkpoint=$ENC
    run finetune-s1 encoder=finetune seed=1 encoder.checkpoint=$ENC
    run finetune-s2 encoder=finetune seed=2 encoder.checkpoint=$ENC
    ;;
  B)
    run none-s0 encoder=none seed=0
    wait_for_encoder
    run frozen-s2 encoder=frozen seed=2 encoder.checkpoint=$ENC
    run none-s1 encoder=none seed=1
    run none-s2 encoder=none seed=2
    run mlp-s0 encoder=none encoder.pixel_policy=mlp encoder.scale_pixels=false seed=0
    ;;
esac
