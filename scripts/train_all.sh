#!/usr/bin/env bash
# Train the policies compared in docs/results.md as three Hydra sweeps (imap-train -m, one run per
# config; the basic launcher runs them one after another), log the wall time of each sweep, and
# export each final checkpoint to imap/checkpoints/<config>.pt (what imap-eval loads by name).
# Usage: bash scripts/train_all.sh [FRAMES_MAIN] [FRAMES_OPEN_CLOSE] [FRAMES_VOXEL]
# Extra imap-train overrides for every run in TRAIN_ARGS, e.g. on a Slurm cluster (dist extra):
#   TRAIN_ARGS="hydra/launcher=submitit_slurm hydra.launcher.timeout_min=600" bash scripts/train_all.sh
set -euo pipefail
cd "$(dirname "$0")/.."
main=${1:-150000}
oc=${2:-100000}
vox=${3:-80000}
log=runs/train_all.log
mkdir -p runs
read -r -a extra <<< "${TRAIN_ARGS:-}"
sweep() {
  local frames=$1 t0; shift
  t0=$(date +%s)
  echo "$(date -Is) start $* frames=$frames" | tee -a "$log"
  .venv/bin/imap-train -m "$@" train.frames="$frames" "${extra[@]}" --no-progress
  echo "$(date -Is) done $* frames=$frames wall_s=$(( $(date +%s) - t0 ))" | tee -a "$log"
}
sweep "$main" conf/interact_nav.yaml conf/nav.yaml conf/interact.yaml
sweep "$oc" conf/interact_nav_openclose.yaml
sweep "$vox" conf/interact_nav_voxel.yaml
# each sweep directory (runs/multirun/<name>__<time>/) names its job's run directory
for cfg in interact_nav nav interact interact_nav_openclose interact_nav_voxel; do
  sweep_dir=$(ls -td runs/multirun/"$cfg"__*/ | head -1)
  .venv/bin/python -m imap.rl.export "$(cat "$sweep_dir/0/run_dir.txt")" "imap/checkpoints/$cfg.pt"
done
