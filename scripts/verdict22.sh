#!/usr/bin/env bash
# Issue 22's verdict measure (fixed in docs/results.md before the runs were read): the voxels protocol
# in the cluttered world, 5 episodes x 1024 steps per kitchen, on the eval kitchens and on the kitchens
# of neither split (test), for each policy given; one output per policy and split, merged afterwards
# with the scripted pair (docs/data/eval/vox_clutter_{eval,test}) by --include:
#   scripts/verdict22.sh NAME=POLICY ...     e.g. nav_clutter_s0=docs/data/runs/issue22/nav_clutter_s0/policy.pt
# Environment: OUT (docs/data/eval/issue22/verdict), WORKERS (2).
set -u
cd "$(dirname "$0")/.."
OUT=${OUT:-docs/data/eval/issue22/verdict}
for spec in "$@"; do
  name=${spec%%=*}; policy=${spec#*=}
  [ -e "$policy" ] || { echo "verdict22.sh: no policy $policy ($spec)" >&2; exit 2; }
  for split in eval test; do
    [ -f "$OUT/${name}_$split/summary.json" ] && continue
    echo "=== $(date -u +%T) $name $split"
    .venv/bin/imap-eval voxels --config conf/clutter/nav.yaml --policies "$policy" --scenes "$split" \
      --episodes 5 --steps 1024 --no-record --workers "${WORKERS:-2}" --no-progress --overwrite \
      --out "$OUT/${name}_$split" || exit $?
  done
done
echo "=== $(date -u +%T) done"
