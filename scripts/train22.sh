#!/usr/bin/env bash
# Issue 22's long runs (1,000,000 frames, $TRAIN_FRAMES): scripts/chain.sh in runs/issue22 (TRAIN_ROOT),
# data to docs/data/runs/issue22/NAME/, each run then measured on the voxels protocol:
#   scripts/train22.sh [--after PID] NAME@CONFIG[:override,override] ...
# e.g. scripts/train22.sh nav_clutter_s0@conf/clutter/nav.yaml:seed=0 nav_clutter_s1@conf/clutter/nav.yaml:seed=1
cd "$(dirname "$0")/.."
GROUP=issue22 FRAMES=${TRAIN_FRAMES:-1000000} ROOT=${TRAIN_ROOT:-runs/issue22} DATA=${TRAIN_DATA:-docs/data} \
  EVAL=${TRAIN_EVAL:-voxels} exec scripts/chain.sh "$@"
