"""Training throughput for a config: collection and update together, and each alone.

``python -m imap.bench.train [CONFIG] [key=value ...] [--batches N] [--ray]`` (default
``conf/interact_nav.yaml``: 12 envs over 2 worker processes, 256 steps per env per batch, 4 epochs
of minibatch 128) measures, after one warm-up batch, in one run:

* ``collect_fps``: frames per second of the collector alone (policy inference in the workers);
* ``update_fps``: frames per second of GAE + the PPO epochs on the collected batches;
* ``train_fps``: frames over the time of collection + update (what a training run gets).

``--ray`` also measures the same config with ``collector.backend=ray`` (the env workers as Ray
actors on a private local cluster, or on ``collector.address``), side by side in one run: both
collectors are built up front and take turns batch by batch, so that the machine's load (a shared
machine) hits both alike.

``--memory`` also measures the config with ``model.memory=gru`` (the recurrent policy) and
``--voxel-gain W`` with ``reward.voxel_gain=W`` (the mapper running in every env for its reward),
in the same interleaved way; their ``train_fps`` are given as ratios over the plain config's.

Last line: ``{"bench": "train", "train_fps": ..., "collect_fps": ..., "update_fps": ...,
"minutes_per_1M_frames": ...}``; with ``--ray`` also ``"ray": {the same for Ray}`` and
``"ray_over_local_collect_fps"``; with ``--memory`` ``"gru": {...}`` and ``"gru_over_cnn_train_fps"``;
with ``--voxel-gain`` ``"voxel": {...}`` and ``"voxel_over_plain_train_fps"``; with ``--gpu`` (the learner
on ``device=cuda``) ``"gpu": {...}`` and ``"gpu_over_cpu_update_fps"`` (``scripts/gpu_check.sh``).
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


def measure(cfgs: dict, batches: int) -> dict[str, dict]:
    """Collection and update rates of each config's collector over ``batches`` batches after a
    warm-up one. With several configs the collectors are built together and take turns batch by
    batch (in alternating order), so that a change in the machine's load hits them alike."""
    with tempfile.TemporaryDirectory() as tmp:
        runs = {}
        try:
            for name, cfg in cfgs.items():
                trainer = Trainer(cfg, RunPaths(Path(tmp) / name))
                per_batch = int(cfg.env.num_envs) * int(cfg.train.steps_per_env)
                collector = trainer.make_collector(per_batch * (batches + 1))
                runs[name] = {"trainer": trainer, "collector": collector, "it": iter(collector),
                              "collect": 0.0, "update": 0.0, "frames": 0}
            names = list(runs)
            for b in range(batches + 1):
                for name in names if b % 2 == 0 else names[::-1]:
                    r = runs[name]
                    t0 = time.perf_counter()
                    batch = next(r["it"])
                    t1 = time.perf_counter()
                    r["trainer"].update(batch)
                    r["collector"].update_policy_weights_()
                    t2 = time.perf_counter()
                    if b == 0:
                        continue  # warm-up: worker start, shader compilation, first allocation
                    r["collect"] += t1 - t0
                    r["update"] += t2 - t1
                    r["frames"] += batch.numel()
        finally:
            for r in runs.values():
                r["collector"].shutdown()
    out = {}
    for name, r in runs.items():
        o = {"train_fps": round(r["frames"] / (r["collect"] + r["update"]), 1),
             "collect_fps": round(r["frames"] / r["collect"], 1), "update_fps": round(r["frames"] / r["update"], 1)}
        o["minutes_per_1M_frames"] = round(1e6 / o["train_fps"] / 60, 1)
        out[name] = o
    return out


def _print(label: str, out: dict) -> None:
    print(f"  {label}: collection only {out['collect_fps']:8.1f} frames/s   update only {out['update_fps']:8.1f} "
          f"frames/s   train {out['train_fps']:8.1f} frames/s -> {out['minutes_per_1M_frames']} min per 1M frames")


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("config", nargs="?", default="conf/interact_nav.yaml")
    p.add_argument("overrides", nargs="*")
    p.add_argument("--batches", type=int, default=3, help="measured batches (after one warm-up batch)")
    p.add_argument("--ray", action="store_true", help="also measure collector.backend=ray, side by side")
    p.add_argument("--memory", action="store_true", help="also measure model.memory=gru, side by side")
    p.add_argument("--gpu", action="store_true", help="also measure the learner on device=cuda, side by side")
    p.add_argument("--voxel-gain", type=float, default=None, metavar="W",
                   help="also measure reward.voxel_gain=W (mapping in every env), side by side")
    args = p.parse_args(argv)
    if args.voxel_gain is not None and not args.voxel_gain > 0:
        p.error(f"--voxel-gain must be positive, got {args.voxel_gain}")
    cfg = load_config(args.config, args.overrides)
    per_batch = int(cfg.env.num_envs) * int(cfg.train.steps_per_env)
    print(f"{cfg.name}: {cfg.env.num_envs} envs over {cfg.env.num_workers} workers, {per_batch} frames/batch, "
          f"{args.batches} measured batches, torch threads {torch.get_num_threads()}, "
          f"{cfg.train.epochs} epochs of minibatch {cfg.train.minibatch}")
    cfgs = {"local": cfg.copy()}
    OmegaConf.update(cfgs["local"], "collector.backend", "local")
    if args.ray:
        cfgs["ray"] = cfg.copy()
        OmegaConf.update(cfgs["ray"], "collector.backend", "ray")
    if args.memory:
        cfgs["gru"] = cfgs["local"].copy()
        OmegaConf.update(cfgs["gru"], "model.memory", "gru")
        from imap.config import validate

        validate(cfgs["gru"])  # train.sequence must divide the rollout and the minibatch
    if args.gpu:
        from imap.rl.checks import learner_device

        cfgs["gpu"] = cfgs["local"].copy()
        OmegaConf.update(cfgs["gpu"], "device", "cuda")
        try:
            learner_device(cfgs["gpu"])
        except ValueError as err:
            p.error(str(err))
    if args.voxel_gain is not None:
        cfgs["voxel"] = cfgs["local"].copy()
        OmegaConf.update(cfgs["voxel"], "reward.voxel_gain", float(args.voxel_gain))
    rates = measure(cfgs, args.batches)
    out = {"bench": "train", **rates["local"]}
    _print(f"local ({cfg.env.num_workers} worker processes)", out)
    if args.ray:
        out["ray"] = rates["ray"]
        _print(f"ray   ({cfg.env.num_workers} Ray actors)     ", out["ray"])
        out["ray_over_local_collect_fps"] = round(out["ray"]["collect_fps"] / out["collect_fps"], 3)
        print(f"  Ray collection / local collection: {out['ray_over_local_collect_fps']:.2f}")
    for name, label, key in (("gpu", "device=cuda (learner)", "gpu_over_cpu_update_fps"),
                             ("gru", "model.memory=gru", "gru_over_cnn_train_fps"),
                             ("voxel", f"reward.voxel_gain={args.voxel_gain}", "voxel_over_plain_train_fps")):
        if name in rates:
            out[name] = rates[name]
            _print(f"{label:<24}", out[name])
            field = "update_fps" if name == "gpu" else "train_fps"
            out[key] = round(out[name][field] / out[field], 3)
            print(f"  {label} / {cfg.name}: {out[key]:.3f} of its {field.replace('_fps', '')} speed")
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
