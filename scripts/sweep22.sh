#!/usr/bin/env bash
# Issue 22's sweep in the cluttered world: scripts/chain.sh with each run
# conf/clutter/interact_nav.yaml + its overrides, seed 0, $SWEEP_FRAMES (153,600) frames, no evaluation
# during training, then the measure fixed before the runs (docs/results.md, issue 22):
#   scripts/sweep22.sh [--after PID] NAME:override,override ... [LOOK] [BENCH]
cd "$(dirname "$0")/.."
args=()
for spec in "$@"; do
  case "$spec" in
    --after|LOOK|BENCH|[0-9]*) args+=("$spec") ;;
    *) name=${spec%%:*}; ov=${spec#*:}; [ "$ov" = "$spec" ] && ov=""
       args+=("$name@conf/clutter/interact_nav.yaml:train.eval_every=0${ov:+,$ov}") ;;
  esac
done
GROUP=sweep22 FRAMES=${SWEEP_FRAMES:-153600} ROOT=${SWEEP_ROOT:-runs/sweep22} DATA=${SWEEP_DATA:-docs/data} \
  EVAL=voxels exec scripts/chain.sh "${args[@]}"
