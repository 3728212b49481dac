#!/usr/bin/env bash
# Issue 23's ablations (the measure fixed in docs/results.md, "Issue 23's ablations", before the runs):
# one deviation from the original code at a time, switched to the original's value, against the paper
# setting as shipped (faithful), for interact_nav and interact; seed 0, $ABL_FRAMES (307,200) frames each,
# then the coverage protocol at its defaults on the eval kitchens (scripts/chain.sh EVAL=coverage):
#   scripts/ablate23.sh [--after PID] [AGENT:CHANGE ...]
# AGENT: interact_nav or interact; CHANGE: faithful (no change), counter_run, channels_original, grid
# (conf/ablation/), arch_original (+model=original). Default: all ten, interact_nav's first.
# Runs are named abl23_AGENT_CHANGE, their data go to docs/data/runs/issue23/ and docs/data/eval/issue23/.
cd "$(dirname "$0")/.."
override() {
  case "$1" in
    faithful) echo "" ;;
    counter_run|channels_original|grid) echo "+ablation=$1" ;;
    arch_original) echo "+model=original" ;;
    *) echo "ablate23.sh: unknown change $1 (faithful, counter_run, channels_original, grid, arch_original)" >&2; return 2 ;;
  esac
}
args=()
[ "${1:-}" = "--after" ] && { args+=("$1" "$2"); shift 2; }
specs=("$@")
if [ ${#specs[@]} -eq 0 ]; then
  for agent in interact_nav interact; do
    for change in faithful counter_run channels_original grid arch_original; do specs+=("$agent:$change"); done
  done
fi
for spec in "${specs[@]}"; do  # every spec checked before any work starts
  agent=${spec%%:*}; change=${spec#*:}
  case "$agent" in interact_nav|interact) ;; *) echo "ablate23.sh: unknown agent in $spec (interact_nav, interact)" >&2; exit 2 ;; esac
  ov=$(override "$change") || exit 2
  args+=("abl23_${agent}_${change}@conf/$agent.yaml:seed=0${ov:+,$ov}")
done
GROUP=issue23 FRAMES=${ABL_FRAMES:-307200} ROOT=${ABL_ROOT:-runs/issue23} DATA=${ABL_DATA:-docs/data} \
  EVAL=coverage exec scripts/chain.sh "${args[@]}"
