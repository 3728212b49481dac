#!/usr/bin/env bash
# The evaluation runs behind docs/results.md, with the policies shipped in imap/checkpoints/.
# (scripts/train_all.sh trains and exports those policies.) Outputs: runs/eval/<name>/.
set -euo pipefail
cd "$(dirname "$0")/.."
ev=".venv/bin/imap-eval --overwrite"  # a rerun replaces its earlier outputs (imap-eval refuses a used --out)
w=${WORKERS:-2}
# Figure 4: the paper's budget (5 eval scenes x 10 episodes x 1024 steps)
$ev coverage --policies random frontier autoscan --workers "$w" --out runs/eval/coverage_baselines
$ev coverage --policies interact_nav nav interact interact_nav_voxel --include runs/eval/coverage_baselines \
    --workers "$w" --out runs/eval/coverage
# kitchens of neither split (generated from other names): generalisation of the learned policies
$ev coverage --policies interact_nav nav --scenes test --workers "$w" --out runs/eval/coverage_test
# Figures 5 and 6: 5 eval scenes x 2 episodes x 400 steps, maps recorded; SC and OQ
$ev voxels --policies random frontier autoscan interact_nav nav interact --workers "$w" --out runs/eval/voxels
# Figure 7: occlusion_shelf x 5 episodes x 400 steps
$ev occlusion --policies random frontier interact_nav nav interact --workers "$w" --out runs/eval/occlusion
# open/close (beyond the paper): every policy with open/close actions, 4 episodes per scene
$ev coverage --policies random frontier interact_nav_openclose --open-close --episodes 4 --workers "$w" \
    --out runs/eval/coverage_openclose
