"""Cost of the :class:`~imap.transforms.quality_map.QualityMap` transform vs. the env step it wraps.

``python -m imap.bench.quality_map [--scene NAME] [--steps N] [--stride S]`` measures, after warm-up,
in one process, on one ``KitchenEnv`` (num_envs=1, 80x80) with random navigation actions:

* ``env_step_ms``: one bare ``KitchenEnv.step``;
* ``ms_per_step``: the transform's work for one step (``QualityMap._call``: integrate the frame
  and write the egocentric crop), timed on the frames of the same rollout replayed through it,
  split into ``integrate_ms`` and ``crop_ms``;
* ``transformed_step_ms``: one ``TransformedEnv(KitchenEnv, QualityMap).step`` end to end.

Passes are interleaved and the best of ``--repeats`` is kept (other processes on a 2-core machine
move single passes a lot). Last line:
``{"bench": "quality_map", "ms_per_step": ..., "env_step_ms": ..., "ratio": ..., ...}``.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch
from torchrl.envs import TransformedEnv

from imap import keys
from imap.bench.env import random_rollout_ms as _rollout
from imap.envs import KitchenEnv
from imap.mapping.quality_grid import heading_of
from imap.transforms.quality_map import QualityMap


def _replay(t: QualityMap, frames: list) -> tuple[float, float, float]:
    """ms per frame of ``t._call`` and of its two parts, on recorded frames."""
    t0 = time.perf_counter()
    for td in frames:
        t._call(td)
    call = (time.perf_counter() - t0) / len(frames) * 1e3
    g = t.grids[0]
    data = [(td[keys.DEPTH][0, 0].numpy(), td[keys.INSTANCE][0, 0].numpy(), td[keys.K][0].numpy(),
             td[keys.T_WORLD_CAM][0].numpy().astype(np.float64)) for td in frames]
    t0 = time.perf_counter()
    for d in data:
        g.integrate(*d)
    t1 = time.perf_counter()
    for d in data:
        g.crop(d[3][0, 3], d[3][1, 3], heading_of(d[3]))
    t2 = time.perf_counter()
    return call, (t1 - t0) / len(data) * 1e3, (t2 - t1) / len(data) * 1e3


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scene", default="kitchen_train_00")
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--stride", type=int, default=2)
    args = p.parse_args(argv)
    base = KitchenEnv({"scenes": args.scene, "max_steps": 10_000}, num_envs=1, seed=0)
    env = TransformedEnv(base, QualityMap({"stride": args.stride}))
    t = env.transform
    gen = torch.Generator().manual_seed(0)
    frames: list = []
    _rollout(base, 50, gen), _rollout(env, 50, gen)  # warm-up: shaders, caches
    env.reset()  # the transform's map state for the replay
    env_ms, tr_ms, call_ms, int_ms, crop_ms = [], [], [], [], []
    for _ in range(args.repeats):  # interleaved, so that machine noise hits all alike
        frames.clear()
        env_ms.append(_rollout(base, args.steps, gen, frames))
        tr_ms.append(_rollout(env, args.steps, gen))
        c, i, k = _replay(t, frames)
        call_ms.append(c), int_ms.append(i), crop_ms.append(k)
    e, tr, c = min(env_ms), min(tr_ms), min(call_ms)
    cfg = t.config
    print(f"scene {args.scene}, 80x80, stride {args.stride}, {t.num_channels} channels, "
          f"{cfg.num_cells}x{cfg.num_cells} cells, crop {cfg.crop_size}x{cfg.crop_size}; "
          f"{args.steps} steps x {args.repeats} repeats (best of)")
    print(f"  KitchenEnv.step             {e:8.3f} ms")
    print(f"  QualityMap per step         {c:8.3f} ms   (integrate {min(int_ms):.3f}, crop {min(crop_ms):.3f})")
    print(f"  TransformedEnv.step         {tr:8.3f} ms")
    print(f"  ratio transform / env step  {c / e:8.3f}")
    out = {"bench": "quality_map", "ms_per_step": round(c, 3), "env_step_ms": round(e, 3), "ratio": round(c / e, 3),
           "integrate_ms": round(min(int_ms), 3), "crop_ms": round(min(crop_ms), 3),
           "transformed_step_ms": round(tr, 3), "stride": args.stride, "scene": args.scene}
    print(json.dumps(out))
    env.close()
    return out


if __name__ == "__main__":
    main()
