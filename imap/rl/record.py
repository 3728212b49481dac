"""Record a mapping episode of a trained policy (or of the random policy) as a Rerun file."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import torch
from torchrl.envs import Transform, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type

from imap.envs import KitchenEnv
from imap.transforms import PanopticMapping, make_transforms


def record_episode(checkpoint: str | Path | None, scene: str, out_dir: str | Path, seed: int = 0,
                   steps: int | None = None, mesh_every: int = 10, transforms: Sequence[Transform] = ()) -> Path:
    """Run one episode on ``scene`` with the checkpoint's policy (a file, a run directory or a shipped
    name, see :func:`imap.rl.checkpoint.load_policy`; ``None``: uniformly random actions), mapping
    every frame, and write ``<out_dir>/env0_ep0000.rrd``; returns its path.

    ``transforms`` are appended after the standard chain (e.g. a
    :class:`~imap.transforms.rosbag.RosbagRecorder` that exports the same episode)."""
    from omegaconf import OmegaConf

    from imap.rl.checkpoint import load_policy
    from imap.rl.envs import world_options

    modules, cfg = None, None
    if checkpoint is not None:
        modules, cfg = load_policy(checkpoint)
        env_cfg = world_options(cfg.env)
        reward = OmegaConf.to_container(cfg.reward)
        map_cfg = {k: v for k, v in OmegaConf.to_container(cfg.mapping).items()
                   if k not in ("enabled", "completeness_every")}
    else:
        env_cfg, reward, map_cfg = {}, {"alpha": 1.0, "beta": 0.2}, {}
    env_cfg["scenes"] = scene
    if steps is not None:
        env_cfg["max_steps"] = int(steps)
    out_dir = Path(out_dir)
    mapping = PanopticMapping(map_cfg, record_dir=out_dir, mesh_every=mesh_every)
    base = KitchenEnv(env_cfg, num_envs=1, seed=seed)
    env = TransformedEnv(base, make_transforms(reward, observation=False, mapping=mapping))
    for t in transforms:
        env.append_transform(t)
    try:
        with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
            env.rollout(base.cfg.max_steps, modules.policy if modules is not None else None, break_when_any_done=True)
        paths = mapping.close_recordings()
    finally:
        env.close()
    return paths[-1]
