"""Training throughput for a config: collection and update together, and each alone.

``python -m imap.bench.train [CONFIG] [key=value ...] [--batches N]`` (default
``conf/interact_nav.yaml``: 12 envs over 2 worker processes, 256 steps per env per batch, 4 epochs
of minibatch 128) measures, after one warm-up batch, in one run:

* ``collect_fps``: frames per second of the collector alone (policy inference in the workers);
* ``update_fps``: frames per second of GAE + the PPO epochs on the collected batches;
* ``train_fps``: frames over the time of collection + update (what a training run gets).

Last line: ``{"bench": "train", "train_fps": ..., "collect_fps": ..., "update_fps": ...,
"minutes_per_1M_frames": ...}``.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time

import torch

from imap.config import load_config
from imap.rl.trainer import RunPaths, Trainer


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("config", nargs="?", default="conf/interact_nav.yaml")
    p.add_argument("overrides", nargs="*")
    p.add_argument("--batches", type=int, default=3, help="measured batches (after one warm-up batch)")
    args = p.parse_args(argv)
    cfg = load_config(args.config, args.overrides)
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(cfg, RunPaths(__import__("pathlib").Path(tmp)))
        per_batch = int(cfg.env.num_envs) * int(cfg.train.steps_per_env)
        collector = trainer.make_collector(per_batch * (args.batches + 1))
        t_collect, t_update, frames = 0.0, 0.0, 0
        it = iter(collector)
        for b in range(args.batches + 1):
            t0 = time.perf_counter()
            batch = next(it)
            t1 = time.perf_counter()
            trainer.update(batch)
            collector.update_policy_weights_()
            t2 = time.perf_counter()
            if b == 0:
                continue  # warm-up: worker start, shader compilation, first allocation
            t_collect += t1 - t0
            t_update += t2 - t1
            frames += batch.numel()
        collector.shutdown()
    out = {"bench": "train", "train_fps": round(frames / (t_collect + t_update), 1),
           "collect_fps": round(frames / t_collect, 1), "update_fps": round(frames / t_update, 1)}
    out["minutes_per_1M_frames"] = round(1e6 / out["train_fps"] / 60, 1)
    print(f"{cfg.name}: {cfg.env.num_envs} envs over {cfg.env.num_workers} workers, {per_batch} frames/batch, "
          f"{args.batches} measured batches, torch threads {torch.get_num_threads()}")
    print(f"  collection only {out['collect_fps']:8.1f} frames/s")
    print(f"  update only     {out['update_fps']:8.1f} frames/s  ({cfg.train.epochs} epochs, minibatch {cfg.train.minibatch})")
    print(f"  train           {out['train_fps']:8.1f} frames/s  -> {out['minutes_per_1M_frames']} min per 1M frames")
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
