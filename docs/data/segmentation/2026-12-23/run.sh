#!/usr/bin/env bash
# Issue 26 item 5: the segmentation network's data, training and quality (run from the repository
# root; its data in runs/segmentation/, its figures and log here).
set -eu
D=docs/data/segmentation/2026-12-23
PY=.venv/bin/python
$PY -m imap.rl.segmentation collect --config conf/clutter/interact_nav.yaml --out runs/segmentation/data_train --scenes train --samples 6000 --seed 0 --no-progress
$PY -m imap.rl.segmentation collect --config conf/clutter/interact_nav.yaml --out runs/segmentation/data_eval --scenes eval --samples 1000 --seed 1 --no-progress
$PY -m imap.rl.segmentation collect --config conf/clutter/interact_nav.yaml --out runs/segmentation/data_test --scenes test --samples 1000 --seed 2 --no-progress
$PY -m imap.rl.segmentation train --data runs/segmentation/data_train --out runs/segmentation/segmentation_unet.pt --epochs 8 --no-progress
$PY -m imap.rl.segmentation evaluate --model runs/segmentation/segmentation_unet.pt --data runs/segmentation/data_eval --json $D/eval.json
$PY -m imap.rl.segmentation evaluate --model runs/segmentation/segmentation_unet.pt --data runs/segmentation/data_test --json $D/test.json
# (2026-12-23 12:53) evaluated again after split_instances kept the objects without seed pixels (small
# objects that are all rim): the JSON files hold these figures; log.txt has both
