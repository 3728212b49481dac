#!/usr/bin/env bash
# Issue 26 item 4's measure (fixed in docs/affordances.md before the run was read): the learned-channel
# agent against the GT-channel interact_nav (seed 0, 1M frames) on the same episodes —
# the coverage protocol at its defaults on the eval kitchens and on the kitchens of neither split, and
# the voxels protocol at its defaults, the shipped interact_nav (seed 0) run beside it in each:
#   scripts/verdict26.sh POLICY          e.g. docs/data/runs/issue26/interact_nav_learned_s0/policy.pt
# Environment: OUT (docs/data/eval/issue26), WORKERS (2).
set -u
cd "$(dirname "$0")/.."
OUT=${OUT:-docs/data/eval/issue26}
policy=${1:?usage: scripts/verdict26.sh POLICY}
[ -e "$policy" ] || { echo "verdict26.sh: no policy $policy" >&2; exit 2; }
run() {  # out protocol scenes args...
  local out=$1 protocol=$2 scenes=$3; shift 3
  [ -f "$OUT/$out/summary.json" ] && return 0
  echo "=== $(date -u +%T) $out"
  .venv/bin/imap-eval "$protocol" "$@" --scenes "$scenes" --workers "${WORKERS:-2}" \
    --no-progress --overwrite --out "$OUT/$out" || exit $?
}
# cov_1m, cov_test_1m and vox_1m predate the shards --include reads (no arrays.npz / jobs.pkl.gz):
# the reference, the shipped interact_nav (seed 0, the same checkpoint), is run again beside it
run cov_eval coverage eval --policies interact_nav "$policy"
run cov_test coverage test --policies interact_nav "$policy"
run vox_eval voxels eval --policies interact_nav "$policy" --no-record
echo "=== $(date -u +%T) done"
