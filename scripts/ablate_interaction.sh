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
# The settings live in the ablation config group (conf/ablation/; also counter_run, channels_original,
# grid of issue 23 and learned_affordance of issue 26).
# Usage: scripts/ablate_interaction.sh [RUN_DIR] [FRAMES] [NAMES...]
set -euo pipefail
cd "$(dirname "$0")/.."
RUN_DIR=${1:-runs/ablations}; FRAMES=${2:-92160}; shift 2 || true
NAMES=("$@"); [ ${#NAMES[@]} -gt 0 ] || NAMES=(faithful legacy view puts open reach1)
# each name is a file of the ablation config group (conf/ablation/<name>.yaml), faithful the shipped config
for n in "${NAMES[@]}"; do
  if [ "$n" = faithful ]; then o=""
  elif [ -f "conf/ablation/$n.yaml" ]; then o="+ablation=$n"
  else echo "unknown ablation $n (faithful or one of: $(ls conf/ablation | sed 's/.yaml//' | tr '\n' ' '))" >&2; exit 2
  fi
  .venv/bin/imap-train conf/interact_nav.yaml name="abl_$n" run_dir="$RUN_DIR" train.frames="$FRAMES" $o
done
