#!/usr/bin/env bash
set -eu
cd /work/main
M=".venv/bin/python -m imap.rl.affordance"
echo "=== $(date -u +%T) train interaction 30"
$M train --data /work/aff/data_train --out /work/aff/unet2_interaction.pt --supervision interaction --epochs 30 --no-progress
echo "=== $(date -u +%T) train gt 6"
$M train --data /work/aff/data_train --out /work/aff/unet2_gt.pt --supervision gt --epochs 6 --no-progress
for m in interaction gt; do for s in eval test; do
  echo "=== $(date -u +%T) evaluate $m $s"
  $M evaluate --model /work/aff/unet2_$m.pt --data /work/aff/data_$s --json /work/aff/eval2_${m}_$s.json
done; done
echo "=== $(date -u +%T) done"
