#!/usr/bin/env bash
# Train the policies compared in docs/results.md, one after the other, log the wall time of each run,
# and export each final checkpoint to imap/checkpoints/<config>.pt (what imap-eval loads by name).
# Usage: bash scripts/train_all.sh [FRAMES_MAIN] [FRAMES_OPEN_CLOSE] [FRAMES_VOXEL]
set -euo pipefail
cd "$(dirname "$0")/.."
main=${1:-150000}
oc=${2:-100000}
vox=${3:-80000}
log=runs/train_all.log
mkdir -p runs
run() {
  local cfg=$1 frames=$2 t0
  t0=$(date +%s)
  echo "$(date -Is) start $cfg frames=$frames" | tee -a "$log"
  .venv/bin/imap-train "conf/$cfg.yaml" train.frames="$frames" --no-progress
  echo "$(date -Is) done $cfg frames=$frames wall_s=$(( $(date +%s) - t0 ))" | tee -a "$log"
  local run_dir
  run_dir=$(ls -td runs/"$cfg"__0__* | head -1)
  .venv/bin/python -m imap.rl.export "$run_dir" "imap/checkpoints/$cfg.pt"
}
run interact_nav "$main"
run nav "$main"
run interact "$main"
run interact_nav_openclose "$oc"
run interact_nav_voxel "$vox"
