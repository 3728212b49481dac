"""Picklable env factories for training and evaluation (SAPIEN objects cannot be pickled, so worker
processes get these factories, never env instances)."""

from __future__ import annotations

from functools import partial

from torchrl.envs import TransformedEnv

from imap import keys
from imap.envs import KitchenEnv

TRAINING_EXCLUDE = (keys.DEPTH, keys.INSTANCE, keys.T_WORLD_OBJ, keys.K, keys.T_WORLD_CAM)
_LAYOUT_KEYS = ("num_envs", "num_workers")  # how envs are spread, not how one behaves


def world_options(env_cfg) -> dict:
    """The ``env`` config section as ``WorldConfig`` options (without ``num_envs``/``num_workers``)."""
    from omegaconf import DictConfig, OmegaConf

    items = OmegaConf.to_container(env_cfg, resolve=True) if isinstance(env_cfg, DictConfig) else dict(env_cfg)
    return {k: v for k, v in items.items() if k not in _LAYOUT_KEYS}


def build_env(env_cfg: dict, reward_cfg: dict, num_envs: int, seed: int, masked_actions: bool = False,
              mapping_cfg: dict | None = None, partition_scenes: bool = False, **overrides) -> TransformedEnv:
    """A KitchenEnv with imap's training transforms (observation, [mapping,] reward, coverage,
    episode return). Mapping runs when ``mapping_cfg["enabled"]`` or the reward weights ``voxel_gain``."""
    from imap.transforms import PanopticMapping, make_transforms

    mapping_cfg = dict(mapping_cfg or {})
    enabled = bool(mapping_cfg.pop("enabled", False)) or float(reward_cfg.get("voxel_gain", 0.0)) > 0
    completeness_every = int(mapping_cfg.pop("completeness_every", 0))
    # the reward reads object and part voxels only: skip what nothing in training reads (issue 11)
    from imap.mapping import REWARD_ONLY

    mapping = PanopticMapping({**REWARD_ONLY, **mapping_cfg}, completeness_every=completeness_every) if enabled else None

    env_cfg = {**world_options(env_cfg), **overrides}
    base = KitchenEnv(env_cfg, num_envs=num_envs, alpha=reward_cfg.get("alpha", 1.0),
                      beta=reward_cfg.get("beta", 0.2), seed=seed, partition_scenes=partition_scenes)
    # the policy builds its observation from rgb + affordance (PixelTrunk); large arrays that no
    # training step reads are dropped before they reach the collector
    return TransformedEnv(base, make_transforms(reward_cfg, masked_actions=masked_actions, mapping=mapping,
                                                observation=False, exclude=TRAINING_EXCLUDE))


def env_factory(env_cfg: dict, reward_cfg: dict, num_envs: int, seed: int, masked_actions: bool = False,
                mapping_cfg: dict | None = None, partition_scenes: bool = False, **overrides):
    """``partial(build_env, ...)``: picklable for collector workers."""
    return partial(build_env, dict(env_cfg), dict(reward_cfg), num_envs, seed, masked_actions,
                   dict(mapping_cfg or {}), partition_scenes, **overrides)
