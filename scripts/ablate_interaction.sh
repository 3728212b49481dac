#!/usr/bin/env bash
# Issue 10 ablations: which of the three deviations from the original code stops interact_nav from
# learning to interact. Each run: conf/interact_nav.yaml, one seed, FRAMES frames, its own name.
#   legacy    imap before 2026-12-15: enclosed objects (scene's 0.25), reach-limited affordances, no put reward
#   puts      legacy + the first put onto each receptacle pays R_int
#   open      legacy + no objects inside closed furniture
#   view      legacy + affordance channels over the whole view
#   faithful  all three (conf/interact_nav.yaml as shipped), reach 1.5 m
#   reach1    faithful with the original's 1.0 m reach
#   novel     faithful with affordance channels for what still pays (conf/interact_nav_novel.yaml; not the paper's)
# Usage: scripts/ablate_interaction.sh [RUN_DIR] [FRAMES] [NAMES...]
set -euo pipefail
cd "$(dirname "$0")/.."
RUN_DIR=${1:-runs/ablations}; FRAMES=${2:-92160}; shift 2 || true
NAMES=("$@"); [ ${#NAMES[@]} -gt 0 ] || NAMES=(faithful legacy view puts open reach1)
LEGACY="env.enclosed_fraction=null env.affordance_in_reach=true env.reward_puts=false"
for n in "${NAMES[@]}"; do
  case $n in
    legacy)   o="$LEGACY" ;;
    puts)     o="env.enclosed_fraction=null env.affordance_in_reach=true env.reward_puts=true" ;;
    open)     o="env.enclosed_fraction=0.0 env.affordance_in_reach=true env.reward_puts=false" ;;
    view)     o="env.enclosed_fraction=null env.affordance_in_reach=false env.reward_puts=false" ;;
    faithful) o="" ;;
    reach1)   o="env.reach=1.0" ;;
    novel)    o="env.affordance_novel=true" ;;
    *) echo "unknown ablation $n (legacy puts open view faithful reach1 novel)" >&2; exit 2 ;;
  esac
  .venv/bin/imap-train conf/interact_nav.yaml name="abl_$n" run_dir="$RUN_DIR" train.frames="$FRAMES" $o
done
