#!/usr/bin/env bash
# Issue 22's voxel-gain sweep in the cluttered world, one run after another, each then measured:
#   scripts/sweep22.sh [--after PID] NAME:override,override ...
# Each run: conf/clutter/interact_nav.yaml + its overrides, seed 0, $SWEEP_FRAMES (153,600) frames, no
# evaluation during training. A run whose metrics reach the frames is skipped; one with a checkpoint is
# resumed. Then the measure fixed before the runs (docs/results.md, issue 22): the voxels protocol on
# the eval kitchens, 2 episodes x 1024 steps, in the cluttered world; its output and the run's config,
# metrics and commands go to docs/data/{eval,runs}/sweep22/NAME/.
set -u
cd "$(dirname "$0")/.."
PY=.venv/bin
ROOT=${SWEEP_ROOT:-runs/sweep22}
DATA=${SWEEP_DATA:-docs/data}
FRAMES=${SWEEP_FRAMES:-153600}
mkdir -p "$ROOT"
if [ "${1:-}" = "--after" ]; then
  while kill -0 "$2" 2>/dev/null; do sleep 20; done
  shift 2
fi
run() {  # name, overrides...
  local name=$1; shift
  local dir; dir=$(ls -d "$ROOT"/"$name"__* 2>/dev/null | head -1)
  if [ -n "$dir" ] && [ "$(tail -1 "$dir/metrics.csv" 2>/dev/null | cut -d, -f1)" -ge "$FRAMES" ] 2>/dev/null; then
    echo "skip training $name ($dir done)"
  elif [ -n "$dir" ]; then
    $PY/imap-train conf/clutter/interact_nav.yaml "$@" name=$name run_dir=$ROOT train.frames=$FRAMES \
      train.eval_every=0 resume=$dir --no-progress || return 1
  else
    $PY/imap-train conf/clutter/interact_nav.yaml "$@" name=$name run_dir=$ROOT train.frames=$FRAMES \
      train.eval_every=0 --no-progress || return 1
  fi
  dir=$(ls -d "$ROOT"/"$name"__* | head -1)
  mkdir -p "$DATA/runs/sweep22/$name"
  cp "$dir"/config.yaml "$dir"/metrics.csv "$dir"/commands.jsonl "$DATA/runs/sweep22/$name/"
  [ -f "$dir/resumes.jsonl" ] && cp "$dir/resumes.jsonl" "$DATA/runs/sweep22/$name/"
  if [ ! -f "$DATA/eval/sweep22/$name/summary.json" ]; then
    $PY/imap-eval voxels --config conf/clutter/nav.yaml --policies "$dir" --scenes eval --episodes 2 --steps 1024 \
      --no-record --workers 2 --no-progress --out "$DATA/eval/sweep22/$name" --overwrite
  fi
}
for spec in "${@}"; do
  name=${spec%%:*}; ov=${spec#*:}; [ "$ov" = "$spec" ] && ov=""
  echo "=== $(date -u +%T) $name $ov"
  if [ "$name" = "BENCH" ]; then  # the training-speed benchmark, alone on the machine
    mkdir -p "$DATA/bench/$(date -u +%F)"
    PYTHONPATH=${BENCH_CODE:-$PYTHONPATH} $PY/python -m imap.bench.train conf/clutter/interact_nav.yaml --memory --voxel-gain 0.001 \
      > "$DATA/bench/$(date -u +%F)/train_memory_voxel.txt" 2>&1
  elif [ "$name" = "LOOK" ]; then  # the scripted pair on the same episodes
    [ -f "$DATA/eval/sweep22/frontier/summary.json" ] || $PY/imap-eval voxels --config conf/clutter/nav.yaml \
      --policies frontier frontier_look --scenes eval --episodes 2 --steps 1024 --no-record --workers 2 \
      --no-progress --out "$DATA/eval/sweep22/frontier" --overwrite
  else
    run "$name" ${ov//,/ }
  fi
  echo "=== $(date -u +%T) $name finished rc=$?"
done
