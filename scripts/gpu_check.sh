#!/usr/bin/env bash
# The GPU learner on a machine with CUDA (issue 24), ~2 minutes: a few batches of real training with
# device=cuda (checkpoint written, loads on the CPU), then the training benchmark with the learner on
# the CPU and on the GPU side by side, in one run (its last line is the JSON to quote).
#   bash scripts/gpu_check.sh [OUT_DIR]
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-runs/gpu_check}
PY=.venv/bin/python
$PY -c "import torch, sys; print('torch', torch.__version__, 'cuda', torch.version.cuda, 'available', torch.cuda.is_available()); sys.exit(0 if torch.cuda.is_available() else 1)"
$PY -m imap.cli.train conf/interact_nav.yaml device=cuda env.num_envs=4 env.num_workers=2 train.steps_per_env=64 \
  train.minibatch=128 train.frames=1024 train.eval_every=1024 train.eval_episodes=2 run_dir="$OUT" --no-progress
RUN=$(ls -d "$OUT"/interact_nav__* | tail -1)
CUDA_VISIBLE_DEVICES= $PY -c "from imap.rl.checkpoint import load_policy; load_policy('$RUN'); print('its policy loads without a GPU')"
$PY -m imap.bench.train conf/interact_nav.yaml --gpu --batches 3
