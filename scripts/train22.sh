#!/usr/bin/env bash
# Issue 22's long runs, one after another, each resumed where it stopped (spread over sessions):
#   scripts/train22.sh [--after PID] NAME@CONFIG[:override,override] ...
# e.g. scripts/train22.sh nav_clutter_s0@conf/clutter/nav.yaml:seed=0 nav_clutter_s1@conf/clutter/nav.yaml:seed=1 \
#        interact_nav_gru@conf/interact_nav.yaml:+model=gru
# Each run: CONFIG + overrides, name=NAME, $TRAIN_FRAMES (1,000,000) frames, in $TRAIN_ROOT (runs/issue22);
# its config, metrics, commands and resumes are copied to docs/data/runs/issue22/NAME/ after it stops
# (also when it is interrupted), so a lost run directory loses only the checkpoints.
set -u
cd "$(dirname "$0")/.."
PY=.venv/bin
ROOT=${TRAIN_ROOT:-runs/issue22}
DATA=${TRAIN_DATA:-docs/data}
FRAMES=${TRAIN_FRAMES:-1000000}
mkdir -p "$ROOT"
if [ "${1:-}" = "--after" ]; then
  while kill -0 "$2" 2>/dev/null; do sleep 20; done
  shift 2
fi
save() {  # name dir
  mkdir -p "$DATA/runs/issue22/$1"
  for f in config.yaml metrics.csv commands.jsonl resumes.jsonl; do
    [ -f "$2/$f" ] && cp "$2/$f" "$DATA/runs/issue22/$1/"
  done
}
for spec in "$@"; do
  name=${spec%%@*}; rest=${spec#*@}; config=${rest%%:*}; ov=${rest#*:}; [ "$ov" = "$rest" ] && ov=""
  echo "=== $(date -u +%T) $name $config $ov"
  dir=$(ls -d "$ROOT"/"$name"__* 2>/dev/null | head -1)
  if [ -n "$dir" ] && [ "$(tail -1 "$dir/metrics.csv" 2>/dev/null | cut -d, -f1)" -ge "$FRAMES" ] 2>/dev/null; then
    echo "skip $name ($dir done)"
  elif [ -n "$dir" ]; then
    $PY/imap-train "$config" ${ov//,/ } name=$name run_dir=$ROOT train.frames=$FRAMES resume=$dir --no-progress
  else
    $PY/imap-train "$config" ${ov//,/ } name=$name run_dir=$ROOT train.frames=$FRAMES --no-progress
  fi
  rc=$?
  dir=$(ls -d "$ROOT"/"$name"__* 2>/dev/null | head -1)
  [ -n "$dir" ] && save "$name" "$dir"
  echo "=== $(date -u +%T) $name stopped rc=$rc"
  [ $rc -eq 0 ] || [ $rc -eq 1 ] || exit $rc   # interrupted (130/143): stop the chain too
done
