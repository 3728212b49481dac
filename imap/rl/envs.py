"""Picklable env factories for training and evaluation (SAPIEN objects cannot be pickled, so worker
processes get these factories, never env instances)."""

from __future__ import annotations

from functools import partial

from torchrl.envs import TransformedEnv

from imap.envs import KitchenEnv


def build_env(env_cfg: dict, reward_cfg: dict, num_envs: int, seed: int, masked_actions: bool = False,
              **overrides) -> TransformedEnv:
    """A KitchenEnv with imap's training transforms (observation, reward, coverage, episode return)."""
    from imap.transforms import make_transforms

    env_cfg = {k: v for k, v in env_cfg.items() if k not in ("num_envs", "num_workers")}
    env_cfg.update(overrides)
    base = KitchenEnv(env_cfg, num_envs=num_envs, alpha=reward_cfg.get("alpha", 1.0),
                      beta=reward_cfg.get("beta", 0.2), seed=seed)
    return TransformedEnv(base, make_transforms(reward_cfg, masked_actions=masked_actions))


def env_factory(env_cfg: dict, reward_cfg: dict, num_envs: int, seed: int, masked_actions: bool = False,
                **overrides):
    """``partial(build_env, ...)``: picklable for collector workers."""
    return partial(build_env, dict(env_cfg), dict(reward_cfg), num_envs, seed, masked_actions, **overrides)
