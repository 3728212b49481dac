"""Record a mapping episode of a trained policy (or of the random policy) as a Rerun file."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Sequence

import torch
from torchrl.envs import Transform
from torchrl.envs.utils import ExplorationType, set_exploration_type

from imap.factory import build_env, find_transform
from imap.transforms import MapRecording


def record_episode(checkpoint: str | Path | None, scene: str, out_dir: str | Path, seed: int = 0,
                   steps: int | None = None, mesh_every: int = 10, transforms: Sequence[Transform] = (),
                   config: Mapping[str, Any] | None = None, progress: bool = False) -> Path:
    """Run one episode on ``scene`` with the checkpoint's policy (a file, a run directory or a shipped
    name, see :func:`imap.rl.checkpoint.load_policy`; ``None``: uniformly random actions), mapping
    every frame, and write ``<out_dir>/env0_ep0000.rrd``; returns its path.

    The env is built by :func:`imap.factory.build_env` from the checkpoint's config (its env,
    reward and mapping sections: the mapper's voxel sizes act from there); without a checkpoint,
    from ``config`` (``None``: the defaults). ``transforms`` are appended after the standard chain
    (e.g. a :class:`~imap.transforms.rosbag.RosbagRecorder` that exports the same episode).
    ``progress`` shows a tqdm bar of the episode's steps (on stderr).
    """
    from imap.rl.checkpoint import load_policy

    modules, cfg = None, config
    if checkpoint is not None:
        modules, cfg = load_policy(checkpoint)
    where = {"scenes": scene, **({} if steps is None else {"max_steps": int(steps)})}
    # mapping every frame whatever the config says, completeness scored every 10 steps (its series);
    # a policy samples its own (masked) actions, and random actions span the whole action set
    label = "random" if checkpoint is None else _label(checkpoint)
    env = build_env(cfg, num_envs=1, seed=seed, env=where, mapping={"enabled": True, "completeness_every": 10},
                    masked_actions=False, record_dir=Path(out_dir), mesh_every=mesh_every, record_label=label)
    for t in transforms:
        env.append_transform(t)
    base, recording = env.base_env, find_transform(env, MapRecording)
    try:
        from tqdm.auto import tqdm

        with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM), \
                tqdm(total=base.cfg.max_steps, desc=f"recording {label} on {scene}", unit="step",
                     disable=not progress, leave=False) as bar:
            env.rollout(base.cfg.max_steps, modules.policy if modules is not None else None, break_when_any_done=True,
                        callback=lambda *_: bar.update(1))
        paths = recording.close_recordings()
    finally:
        env.close()
    return paths[-1]


def _label(checkpoint: str | Path) -> str:
    """The policy's name for its colour: a shipped name as given, a run directory's config name (``nav``
    of ``runs/nav__0__...``), else the file's stem."""
    p = Path(checkpoint)
    if p.is_dir():
        return p.name.split("__")[0]
    if p.suffix == ".pt" and p.parent.name == "checkpoints" and p.parent.parent.name:
        run = p.parent.parent.name
        return run.split("__")[0] if "__" in run else p.stem
    return p.stem if p.suffix else str(checkpoint)
