#!/usr/bin/env bash
# Issue 26 item 5: the map from the segmentation network against the map from the simulator's masks,
# both in the world frame, on the same episodes (the voxels protocol, eval kitchens, 1 episode x 1024
# steps per kitchen and policy; the measure fixed before the runs: scripts/compare_segmentation.py).
set -eu
D=docs/data/segmentation/2026-12-23
E=docs/data/eval/segmentation
COMMON=(--policies nav_clutter interact_clutter --scenes eval --episodes 1 --steps 1024 --no-record --workers 2 --no-progress --overwrite)
.venv/bin/imap-eval voxels --config conf/clutter/nav_world_frame.yaml "${COMMON[@]}" --out $E/gt_masks_eval
.venv/bin/imap-eval voxels --config conf/clutter/nav_segmented.yaml "${COMMON[@]}" --out $E/learned_eval
.venv/bin/python scripts/compare_segmentation.py $E/gt_masks_eval $E/learned_eval --json $D/compare_eval.json
# (2026-12-23 13:14) stopped by SIGTERM after ~20 min in the first run, to leave the machine to the GRU training; not measured yet
