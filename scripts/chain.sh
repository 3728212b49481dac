#!/usr/bin/env bash
# A resumable chain of trainings, each then (optionally) measured, one after another; spread it over
# sessions by running it again (finished steps are skipped, a started run is resumed):
#   GROUP=NAME scripts/chain.sh [--after PID] SPEC ...
# SPEC is one of
#   NAME@CONFIG[:override,override]  train CONFIG + overrides as run NAME to $FRAMES frames in $ROOT;
#        its config, metrics, commands and resumes go to $DATA/runs/$GROUP/NAME/ after it stops (also
#        when interrupted), with the unfinished run's checkpoints/latest.pt as latest.pt (on a new
#        machine, without $ROOT, the run is rebuilt from there and resumed) and a finished run's
#        policy as policy.pt (then measured from there); with EVAL=voxels the fixed measure (the voxels protocol on the eval
#        kitchens, 2 episodes x 1024 steps, $EVAL_CONFIG's world) goes to $DATA/eval/$GROUP/NAME/; with
#        EVAL=coverage the coverage protocol at its defaults (the eval kitchens, 10 episodes x 1024 steps)
#   LOOK   the scripted pair frontier / frontier_look on the same episodes, into $DATA/eval/$GROUP/frontier/
#   VERDICT:NAME  issue 22's verdict measure of the finished run NAME (scripts/verdict22.sh: 5 episodes x
#          1024 steps on the eval and the test kitchens) into $DATA/eval/$GROUP/verdict/NAME_{eval,test}/
#   BENCH  the training-speed benchmark (clutter, GRU and voxel gain beside the plain config), alone on
#          the machine, into $DATA/bench/<date>/train_memory_voxel.txt
# Environment: GROUP (required), FRAMES (1,000,000), ROOT (runs/$GROUP), DATA (docs/data), EVAL (empty:
# no measure; voxels; coverage), EVAL_CONFIG (conf/clutter/nav.yaml), BENCH_CODE (PYTHONPATH of the benchmark).
# An interrupted training (rc 130/143) stops the chain; a failed step (rc 1) goes on to the next.
set -u
cd "$(dirname "$0")/.."
PY=.venv/bin
: "${GROUP:?set GROUP, e.g. GROUP=issue22}"
FRAMES=${FRAMES:-1000000}
ROOT=${ROOT:-runs/$GROUP}
DATA=${DATA:-docs/data}
EVAL=${EVAL:-}
EVAL_CONFIG=${EVAL_CONFIG:-conf/clutter/nav.yaml}
case "$EVAL" in ""|voxels|coverage) ;; *) echo "chain.sh: EVAL must be empty, voxels or coverage, got $EVAL" >&2; exit 2 ;; esac
MEASURE=(--scenes eval --episodes 2 --steps 1024 --no-record --workers 2 --no-progress --overwrite)
for spec in "$@"; do  # every spec checked before any work starts
  case "$spec" in
    --after|LOOK|BENCH|VERDICT:*|[0-9]*) ;;
    *@*) config=${spec#*@}; config=${config%%:*}
         [ -f "$config" ] || { echo "chain.sh: no config file $config in $spec" >&2; exit 2; } ;;
    *) echo "chain.sh: bad spec $spec: NAME@CONFIG[:override,...], LOOK, VERDICT:NAME or BENCH" >&2; exit 2 ;;
  esac
done
mkdir -p "$ROOT"
if [ "${1:-}" = "--after" ]; then
  while kill -0 "$2" 2>/dev/null; do sleep 20; done
  shift 2
fi
save() {  # name dir: the run's record, and while it is unfinished its resume point (latest.pt)
  local keep="$DATA/runs/$GROUP/$1"
  mkdir -p "$keep"
  for f in config.yaml metrics.csv commands.jsonl resumes.jsonl; do
    [ -f "$2/$f" ] && cp "$2/$f" "$keep/"
  done
  if [ "$(tail -1 "$2/metrics.csv" 2>/dev/null | cut -d, -f1)" -ge "$FRAMES" ] 2>/dev/null; then
    # finished: its policy (no optimiser state, 4.7 MB) instead of the resume point, for the measure
    # and for shipping on a machine that no longer has $ROOT
    [ -f "$keep/policy.pt" ] || $PY/python -m imap.rl.export "$2" "$keep/policy.pt" --name "$1" >/dev/null
    rm -f "$keep/latest.pt"
  elif [ -f "$2/checkpoints/latest.pt" ]; then  # a new machine has no $ROOT: the next session resumes from here
    cp "$2/checkpoints/latest.pt" "$keep/latest.pt.tmp" && mv "$keep/latest.pt.tmp" "$keep/latest.pt"
  fi
}
restore() {  # name: a run directory rebuilt from save()'s copy when $ROOT lost it (a fresh machine)
  local keep="$DATA/runs/$GROUP/$1" dir="$ROOT/$1__restored"
  [ -f "$keep/latest.pt" ] && [ -f "$keep/config.yaml" ] || return 0
  mkdir -p "$dir/checkpoints"
  for f in config.yaml metrics.csv commands.jsonl resumes.jsonl; do
    [ -f "$keep/$f" ] && cp "$keep/$f" "$dir/"
  done
  cp "$keep/latest.pt" "$dir/checkpoints/latest.pt"
  echo "restored $dir from $keep"
}
train() {  # name config overrides...
  local name=$1 config=$2; shift 2
  local dir; dir=$(ls -d "$ROOT"/"$name"__* 2>/dev/null | head -1)
  [ -n "$dir" ] || { restore "$name"; dir=$(ls -d "$ROOT"/"$name"__* 2>/dev/null | head -1); }
  if [ -z "$dir" ] && [ -f "$DATA/runs/$GROUP/$name/policy.pt" ]; then
    echo "skip training $name (finished on another machine: $DATA/runs/$GROUP/$name/policy.pt)"
    return 0
  fi
  if [ -n "$dir" ] && [ "$(tail -1 "$dir/metrics.csv" 2>/dev/null | cut -d, -f1)" -ge "$FRAMES" ] 2>/dev/null; then
    echo "skip training $name ($dir done)"
    return 0
  fi
  local resume=(); [ -n "$dir" ] && resume=("resume=$dir")
  $PY/imap-train "$config" "$@" name="$name" run_dir="$ROOT" train.frames="$FRAMES" "${resume[@]}" --no-progress
}
for spec in "$@"; do
  echo "=== $(date -u +%T) $spec"
  rc=0
  if [ "$spec" = "BENCH" ]; then
    mkdir -p "$DATA/bench/$(date -u +%F)"
    PYTHONPATH=${BENCH_CODE:-${PYTHONPATH:-}} $PY/python -m imap.bench.train conf/clutter/interact_nav.yaml --memory \
      --voxel-gain 0.001 > "$DATA/bench/$(date -u +%F)/train_memory_voxel.txt" 2>&1 || rc=$?
  elif [ "${spec%%:*}" = "VERDICT" ]; then
    name=${spec#VERDICT:}
    OUT="$DATA/eval/$GROUP/verdict" scripts/verdict22.sh "$name=$DATA/runs/$GROUP/$name/policy.pt" || rc=$?
  elif [ "$spec" = "LOOK" ]; then
    [ -f "$DATA/eval/$GROUP/frontier/summary.json" ] || $PY/imap-eval voxels --config "$EVAL_CONFIG" \
      --policies frontier frontier_look "${MEASURE[@]}" --out "$DATA/eval/$GROUP/frontier" || rc=$?
  else
    name=${spec%%@*}; rest=${spec#*@}; config=${rest%%:*}; ov=${rest#*:}; [ "$ov" = "$rest" ] && ov=""
    train "$name" "$config" ${ov//,/ } || rc=$?
    dir=$(ls -d "$ROOT"/"$name"__* 2>/dev/null | head -1)
    [ -n "$dir" ] && save "$name" "$dir"
    [ -n "$dir" ] || dir="$DATA/runs/$GROUP/$name/policy.pt"  # finished on another machine
    if [ $rc -eq 0 ] && [ "$EVAL" = "voxels" ] && [ ! -f "$DATA/eval/$GROUP/$name/summary.json" ]; then
      $PY/imap-eval voxels --config "$EVAL_CONFIG" --policies "$dir" "${MEASURE[@]}" \
        --out "$DATA/eval/$GROUP/$name" || rc=$?
    elif [ $rc -eq 0 ] && [ "$EVAL" = "coverage" ] && [ ! -f "$DATA/eval/$GROUP/$name/summary.json" ]; then
      $PY/imap-eval coverage --policies "$dir" --scenes eval --workers 2 --no-progress --overwrite \
        --out "$DATA/eval/$GROUP/$name" || rc=$?
    fi
  fi
  echo "=== $(date -u +%T) $spec finished rc=$rc"
  [ $rc -eq 0 ] || [ $rc -eq 1 ] || exit $rc   # interrupted (130/143): stop the chain too
done
