"""Training throughput for a config: collection and update together, and each alone.

``python -m imap.bench.train [CONFIG] [key=value ...] [--batches N] [--ray]`` (default
``conf/interact_nav.yaml``: 12 envs over 2 worker processes, 256 steps per env per batch, 4 epochs
of minibatch 128) measures, after one warm-up batch, in one run:

* ``collect_fps``: frames per second of the collector alone (policy inference in the workers);
* ``update_fps``: frames per second of GAE + the PPO epochs on the collected batches;
* ``train_fps``: frames over the time of collection + update (what a training run gets).

``--ray`` measures the same config a second time with ``collector.backend=ray`` (the env workers
as Ray actors on a private local cluster, or on ``collector.address``), side by side in one run.

Last line: ``{"bench": "train", "train_fps": ..., "collect_fps": ..., "update_fps": ...,
"minutes_per_1M_frames": ...}``; with ``--ray`` also ``"ray": {the same for Ray}`` and
``"ray_over_local_collect_fps"``.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import torch
from omegaconf import OmegaConf

from imap.config import load_config
from imap.rl.trainer import RunPaths, Trainer


def measure(cfg, batches: int) -> dict:
    """Collection and update rates of ``cfg``'s collector over ``batches`` batches after a warm-up one."""
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(cfg, RunPaths(Path(tmp)))
        per_batch = int(cfg.env.num_envs) * int(cfg.train.steps_per_env)
        collector = trainer.make_collector(per_batch * (batches + 1))
        t_collect, t_update, frames = 0.0, 0.0, 0
        try:
            it = iter(collector)
            for b in range(batches + 1):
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
        finally:
            collector.shutdown()
    out = {"train_fps": round(frames / (t_collect + t_update), 1), "collect_fps": round(frames / t_collect, 1),
           "update_fps": round(frames / t_update, 1)}
    out["minutes_per_1M_frames"] = round(1e6 / out["train_fps"] / 60, 1)
    return out


def _print(label: str, cfg, out: dict) -> None:
    print(f"  {label}: collection only {out['collect_fps']:8.1f} frames/s   update only {out['update_fps']:8.1f} "
          f"frames/s   train {out['train_fps']:8.1f} frames/s -> {out['minutes_per_1M_frames']} min per 1M frames")


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("config", nargs="?", default="conf/interact_nav.yaml")
    p.add_argument("overrides", nargs="*")
    p.add_argument("--batches", type=int, default=3, help="measured batches (after one warm-up batch)")
    p.add_argument("--ray", action="store_true", help="also measure collector.backend=ray, side by side")
    args = p.parse_args(argv)
    cfg = load_config(args.config, args.overrides)
    per_batch = int(cfg.env.num_envs) * int(cfg.train.steps_per_env)
    print(f"{cfg.name}: {cfg.env.num_envs} envs over {cfg.env.num_workers} workers, {per_batch} frames/batch, "
          f"{args.batches} measured batches, torch threads {torch.get_num_threads()}, "
          f"{cfg.train.epochs} epochs of minibatch {cfg.train.minibatch}")
    local_cfg = cfg.copy()
    OmegaConf.update(local_cfg, "collector.backend", "local")
    out = {"bench": "train", **measure(local_cfg, args.batches)}
    _print(f"local ({cfg.env.num_workers} worker processes)", cfg, out)
    if args.ray:
        ray_cfg = cfg.copy()
        OmegaConf.update(ray_cfg, "collector.backend", "ray")
        out["ray"] = measure(ray_cfg, args.batches)
        _print(f"ray   ({cfg.env.num_workers} Ray actors)     ", cfg, out["ray"])
        out["ray_over_local_collect_fps"] = round(out["ray"]["collect_fps"] / out["collect_fps"], 3)
        print(f"  Ray collection / local collection: {out['ray_over_local_collect_fps']:.2f}")
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
