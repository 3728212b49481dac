#!/usr/bin/env bash
# issue 26: data, models and their quality (alone on the machine)
set -eu
cd /work/main
PY=.venv/bin/python
M="$PY -m imap.rl.affordance"
echo "=== $(date -u +%T) collect"
$M collect --out /work/aff/data_train --scenes train --samples 8000 --seed 0 --no-progress
$M collect --out /work/aff/data_eval --scenes eval --samples 2000 --seed 1 --no-progress
$M collect --out /work/aff/data_test --scenes test --samples 2000 --seed 2 --no-progress
echo "=== $(date -u +%T) train interaction"
$M train --data /work/aff/data_train --out /work/aff/unet_interaction.pt --supervision interaction --epochs 8 --no-progress
echo "=== $(date -u +%T) train gt"
$M train --data /work/aff/data_train --out /work/aff/unet_gt.pt --supervision gt --epochs 4 --no-progress
for m in interaction gt; do for s in eval test; do
  echo "=== $(date -u +%T) evaluate $m $s"
  $M evaluate --model /work/aff/unet_$m.pt --data /work/aff/data_$s --json /work/aff/eval_${m}_$s.json --no-progress
done; done
echo "=== $(date -u +%T) done"
